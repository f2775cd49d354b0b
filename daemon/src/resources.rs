//! What the process costs: peak resident memory, for `summary.json` and `lad bench`.

/// Peak resident set size in KiB (`VmHWM` from `/proc/self/status`); `None` where there is no
/// procfs (macOS).
pub fn peak_rss_kb() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

#[cfg(test)]
mod tests {
    #[test]
    #[cfg(target_os = "linux")]
    fn reads_a_plausible_figure() {
        let kb = super::peak_rss_kb().expect("procfs on Linux");
        assert!(kb > 100 && kb < 10 * 1024 * 1024, "{kb} KiB");
    }
}

//! `lad ports`: the serial ports, Bluetooth rfcomm devices and USB NXT bricks of this machine,
//! marking those that look like a LEGO NXT and saying which `--robot` reaches each.
//!
//! On Linux everything comes from sysfs (read here directly, so no libudev is needed):
//! `/sys/class/tty/NAME/device` leads to the USB device's `idVendor`/`idProduct`, an rfcomm
//! tty has `address` and `channel` attributes giving the bound Bluetooth address (LEGO's bricks
//! use the OUI 00:16:53), and `/sys/bus/usb/devices/*` lists USB devices (a brick on USB is not
//! a serial port: it speaks LCP over bulk endpoints). Elsewhere serialport's own enumeration is
//! used, and NXT-sounding names (`/dev/tty.NXT-DevB`) are marked.

use std::path::Path;
use std::process::ExitCode;

/// Arguments of `lad ports`.
#[derive(clap::Args)]
pub struct Args {}

/// USB ids of the NXT brick.
const NXT_USB: (u16, u16) = (0x0694, 0x0002);

/// LEGO's Bluetooth OUI, the first half of every NXT's address.
#[cfg_attr(not(target_os = "linux"), allow(dead_code))]
const LEGO_OUI: &str = "00:16:53";

/// One device found.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Found {
    /// What to put after `--robot` (`serial:/dev/ttyACM0`, `nxt:/dev/rfcomm0`, `nxt-usb`).
    pub robot: String,
    /// The device path or USB location.
    pub path: String,
    /// What kind of port.
    pub kind: String,
    /// Whether it looks like an NXT, and why.
    pub nxt: Option<String>,
}

/// List the ports.
pub fn run(_args: Args) -> anyhow::Result<ExitCode> {
    let found = scan_live();
    if found.is_empty() {
        println!("no serial ports, rfcomm devices or USB NXT bricks found");
        println!(
            "(pair a brick and bind it with `sudo rfcomm bind 0 <address>`, or plug it in by USB)"
        );
        return Ok(ExitCode::SUCCESS);
    }
    let w_path = found.iter().map(|f| f.path.len()).max().unwrap_or(0);
    let w_kind = found.iter().map(|f| f.kind.len()).max().unwrap_or(0);
    for f in &found {
        let mark = match &f.nxt {
            Some(why) => format!("NXT? {why}: --robot {}", f.robot),
            None => format!("--robot {}", f.robot),
        };
        println!("{:<w_path$}  {:<w_kind$}  {mark}", f.path, f.kind);
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(target_os = "linux")]
fn scan_live() -> Vec<Found> {
    scan_sysfs(Path::new("/sys"), Path::new("/dev"))
}

#[cfg(not(target_os = "linux"))]
fn scan_live() -> Vec<Found> {
    let ports = serialport::available_ports().unwrap_or_default();
    let mut found: Vec<Found> = ports
        .into_iter()
        .map(|p| {
            let named_nxt = p.port_name.to_ascii_lowercase().contains("nxt");
            let (kind, usb) = match &p.port_type {
                serialport::SerialPortType::UsbPort(u) => (
                    usb_kind(u.vid, u.pid, u.product.as_deref()),
                    Some((u.vid, u.pid)),
                ),
                serialport::SerialPortType::BluetoothPort => ("bluetooth serial".to_owned(), None),
                _ => ("serial".to_owned(), None),
            };
            let nxt = if usb == Some(NXT_USB) {
                Some("USB 0694:0002".to_owned())
            } else if named_nxt {
                Some("named like an NXT".to_owned())
            } else {
                None
            };
            let robot = if nxt.is_some() {
                format!("nxt:{}", p.port_name)
            } else {
                format!("serial:{}", p.port_name)
            };
            Found {
                robot,
                path: p.port_name,
                kind,
                nxt,
            }
        })
        .collect();
    found.sort_by(|a, b| a.path.cmp(&b.path));
    found
}

fn usb_kind(vid: u16, pid: u16, product: Option<&str>) -> String {
    match product {
        Some(p) if !p.is_empty() => format!("usb serial {vid:04x}:{pid:04x} ({p})"),
        _ => format!("usb serial {vid:04x}:{pid:04x}"),
    }
}

// Only the live scan on Linux and the tests use the sysfs reader.
#[cfg_attr(not(target_os = "linux"), allow(dead_code))]
fn read_trimmed(path: &Path) -> Option<String> {
    std::fs::read_to_string(path)
        .ok()
        .map(|s| s.trim().to_owned())
        .filter(|s| !s.is_empty())
}

// Only the live scan on Linux and the tests use the sysfs reader.
#[cfg_attr(not(target_os = "linux"), allow(dead_code))]
fn read_hex16(path: &Path) -> Option<u16> {
    u16::from_str_radix(&read_trimmed(path)?, 16).ok()
}

/// The USB ids (and product string) of the USB device above a sysfs device directory: the
/// first ancestor with `idVendor` and `idProduct` (for ttyACM the interface's parent, for
/// ttyUSB one level further up, above the usb-serial port).
// Only the live scan on Linux and the tests use the sysfs reader.
#[cfg_attr(not(target_os = "linux"), allow(dead_code))]
fn usb_ids_above(device: &Path) -> Option<(u16, u16, Option<String>)> {
    let real = device.canonicalize().ok()?;
    real.ancestors().take(5).find_map(|dir| {
        let vid = read_hex16(&dir.join("idVendor"))?;
        let pid = read_hex16(&dir.join("idProduct"))?;
        Some((vid, pid, read_trimmed(&dir.join("product"))))
    })
}

/// Everything under a sysfs root (`/sys`) whose device file exists under `dev` (`/dev`).
// Only the live scan on Linux and the tests use the sysfs reader.
#[cfg_attr(not(target_os = "linux"), allow(dead_code))]
pub fn scan_sysfs(sys: &Path, dev: &Path) -> Vec<Found> {
    let mut found = Vec::new();
    let tty_dir = sys.join("class/tty");
    let mut names: Vec<String> = std::fs::read_dir(&tty_dir)
        .map(|it| {
            it.flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .collect()
        })
        .unwrap_or_default();
    names.sort();
    for name in &names {
        let dev_path = dev.join(name);
        if !dev_path.exists() {
            continue;
        }
        let path = dev_path.display().to_string();
        let class = tty_dir.join(name);
        if name.starts_with("rfcomm") {
            // The rfcomm tty's own attributes say where it is bound.
            let address = read_trimmed(&class.join("address"));
            let channel = read_trimmed(&class.join("channel"));
            let kind = match (&address, &channel) {
                (Some(a), Some(c)) => format!(
                    "bluetooth rfcomm, bound to {} channel {c}",
                    a.to_ascii_uppercase()
                ),
                (Some(a), None) => format!("bluetooth rfcomm, bound to {}", a.to_ascii_uppercase()),
                _ => "bluetooth rfcomm".to_owned(),
            };
            let nxt = match &address {
                Some(a) if a.to_ascii_uppercase().starts_with(LEGO_OUI) => {
                    Some("LEGO Bluetooth address".to_owned())
                }
                Some(_) => None,
                // Without the address we cannot tell; an rfcomm binding is how bricks are reached.
                None => Some("bluetooth rfcomm (bound address unknown)".to_owned()),
            };
            let robot = if nxt.is_some() {
                format!("nxt:{path}")
            } else {
                format!("serial:{path}")
            };
            found.push(Found {
                robot,
                path,
                kind,
                nxt,
            });
            continue;
        }
        let device = class.join("device");
        if !device.exists() {
            // Virtual terminals and ptys have no device behind them.
            continue;
        }
        let subsystem = device
            .join("subsystem")
            .canonicalize()
            .ok()
            .and_then(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()));
        let (kind, nxt) = match subsystem.as_deref() {
            Some("usb" | "usb-serial") => match usb_ids_above(&device) {
                Some((vid, pid, product)) => {
                    let nxt = ((vid, pid) == NXT_USB).then(|| "USB 0694:0002".to_owned());
                    (usb_kind(vid, pid, product.as_deref()), nxt)
                }
                None => ("usb serial".to_owned(), None),
            },
            Some("pci") => ("pci serial".to_owned(), None),
            Some("pnp" | "serial-base" | "amba") => ("serial".to_owned(), None),
            // Legacy platform UARTs (ttyS4..31 on a PC) exist whether or not there is hardware.
            _ => continue,
        };
        let robot = if nxt.is_some() {
            format!("nxt:{path}")
        } else {
            format!("serial:{path}")
        };
        found.push(Found {
            robot,
            path,
            kind,
            nxt,
        });
    }
    // A brick on USB is not a tty: look for it among all USB devices.
    let usb_dir = sys.join("bus/usb/devices");
    let mut usb: Vec<_> = std::fs::read_dir(&usb_dir)
        .map(|it| it.flatten().map(|e| e.path()).collect())
        .unwrap_or_default();
    usb.sort();
    for dir in usb {
        let ids = (
            read_hex16(&dir.join("idVendor")),
            read_hex16(&dir.join("idProduct")),
        );
        if ids != (Some(NXT_USB.0), Some(NXT_USB.1)) {
            continue;
        }
        let location = dir
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let product = read_trimmed(&dir.join("product"));
        found.push(Found {
            robot: "nxt-usb".into(),
            path: format!("usb {location}"),
            kind: match product {
                Some(p) => format!("usb 0694:0002 ({p})"),
                None => "usb 0694:0002".to_owned(),
            },
            nxt: Some("USB 0694:0002".into()),
        });
    }
    found
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::fs;
    use std::os::unix::fs::symlink;
    use std::path::PathBuf;

    /// A fresh fixture tree laid out like sysfs and /dev.
    fn fixture(name: &str) -> PathBuf {
        let root = std::env::temp_dir().join(format!("lad-ports-{}-{name}", std::process::id()));
        let _ = fs::remove_dir_all(&root);
        fs::create_dir_all(&root).unwrap();
        root
    }

    fn write(path: &Path, text: &str) {
        fs::create_dir_all(path.parent().unwrap()).unwrap();
        fs::write(path, text).unwrap();
    }

    #[test]
    fn finds_usb_serial_rfcomm_and_usb_bricks() {
        let root = fixture("all");
        let (sys, dev) = (root.join("sys"), root.join("dev"));
        // An Arduino on ttyACM0: the tty's device is the USB interface, its parent the device.
        let usbdev = sys.join("devices/pci0000:00/usb1/1-1");
        write(&usbdev.join("idVendor"), "2341\n");
        write(&usbdev.join("idProduct"), "0043\n");
        write(&usbdev.join("product"), "Arduino Uno\n");
        fs::create_dir_all(usbdev.join("1-1:1.0")).unwrap();
        fs::create_dir_all(sys.join("bus/usb")).unwrap();
        symlink(sys.join("bus/usb"), usbdev.join("1-1:1.0/subsystem")).unwrap();
        fs::create_dir_all(sys.join("class/tty/ttyACM0")).unwrap();
        symlink(usbdev.join("1-1:1.0"), sys.join("class/tty/ttyACM0/device")).unwrap();
        // A virtual console: no device, not listed.
        fs::create_dir_all(sys.join("class/tty/tty0")).unwrap();
        // A legacy platform UART: not listed.
        let plat = sys.join("devices/platform/serial8250");
        fs::create_dir_all(&plat).unwrap();
        fs::create_dir_all(sys.join("bus/platform")).unwrap();
        symlink(sys.join("bus/platform"), plat.join("subsystem")).unwrap();
        fs::create_dir_all(sys.join("class/tty/ttyS5")).unwrap();
        symlink(&plat, sys.join("class/tty/ttyS5/device")).unwrap();
        // Two rfcomm bindings: one to a LEGO address, one elsewhere; and one without attributes.
        write(
            &sys.join("class/tty/rfcomm0/address"),
            "00:16:53:0a:0b:0c\n",
        );
        write(&sys.join("class/tty/rfcomm0/channel"), "1\n");
        write(
            &sys.join("class/tty/rfcomm1/address"),
            "11:22:33:44:55:66\n",
        );
        fs::create_dir_all(sys.join("class/tty/rfcomm2")).unwrap();
        // A brick on USB, and a tty whose /dev node is missing (not listed).
        write(&sys.join("bus/usb/devices/2-1/idVendor"), "0694\n");
        write(&sys.join("bus/usb/devices/2-1/idProduct"), "0002\n");
        write(&sys.join("bus/usb/devices/2-1/product"), "NXT\n");
        fs::create_dir_all(sys.join("bus/usb/devices/1-1")).unwrap();
        write(&sys.join("bus/usb/devices/1-1/idVendor"), "2341\n");
        fs::create_dir_all(sys.join("class/tty/ttyUSB9")).unwrap();
        for d in ["ttyACM0", "tty0", "ttyS5", "rfcomm0", "rfcomm1", "rfcomm2"] {
            write(&dev.join(d), "");
        }

        let found = scan_sysfs(&sys, &dev);
        let d = |n: &str| dev.join(n).display().to_string();
        let paths: Vec<&str> = found.iter().map(|f| f.path.as_str()).collect();
        assert_eq!(
            paths,
            [
                d("rfcomm0").as_str(),
                &d("rfcomm1"),
                &d("rfcomm2"),
                &d("ttyACM0"),
                "usb 2-1"
            ]
        );

        assert_eq!(
            found[0].kind,
            "bluetooth rfcomm, bound to 00:16:53:0A:0B:0C channel 1"
        );
        assert_eq!(found[0].nxt.as_deref(), Some("LEGO Bluetooth address"));
        assert_eq!(found[0].robot, format!("nxt:{}", d("rfcomm0")));
        assert_eq!(found[1].nxt, None);
        assert_eq!(found[1].robot, format!("serial:{}", d("rfcomm1")));
        assert_eq!(
            found[2].nxt.as_deref(),
            Some("bluetooth rfcomm (bound address unknown)")
        );
        assert_eq!(found[3].kind, "usb serial 2341:0043 (Arduino Uno)");
        assert_eq!(found[3].nxt, None);
        assert_eq!(found[3].robot, format!("serial:{}", d("ttyACM0")));
        assert_eq!(found[4].kind, "usb 0694:0002 (NXT)");
        assert_eq!(found[4].robot, "nxt-usb");
        assert!(found[4].nxt.is_some());
        let _ = fs::remove_dir_all(&root);
    }

    #[test]
    fn usb_serial_adapter_ids_are_found_further_up() {
        // ttyUSB0 -> .../1-2:1.0/ttyUSB0 (usb-serial port) -> interface -> device with the ids.
        let root = fixture("usbserial");
        let (sys, dev) = (root.join("sys"), root.join("dev"));
        let usbdev = sys.join("devices/usb1/1-2");
        write(&usbdev.join("idVendor"), "0403\n");
        write(&usbdev.join("idProduct"), "6001\n");
        let port = usbdev.join("1-2:1.0/ttyUSB0");
        fs::create_dir_all(&port).unwrap();
        fs::create_dir_all(sys.join("bus/usb-serial")).unwrap();
        symlink(sys.join("bus/usb-serial"), port.join("subsystem")).unwrap();
        fs::create_dir_all(sys.join("class/tty/ttyUSB0")).unwrap();
        symlink(&port, sys.join("class/tty/ttyUSB0/device")).unwrap();
        write(&dev.join("ttyUSB0"), "");
        let found = scan_sysfs(&sys, &dev);
        assert_eq!(found.len(), 1, "{found:?}");
        assert_eq!(found[0].kind, "usb serial 0403:6001");
        let _ = fs::remove_dir_all(&root);
    }

    #[test]
    fn an_empty_or_missing_sysfs_finds_nothing() {
        let root = fixture("empty");
        assert!(scan_sysfs(&root.join("sys"), &root.join("dev")).is_empty());
        let _ = fs::remove_dir_all(&root);
    }
}

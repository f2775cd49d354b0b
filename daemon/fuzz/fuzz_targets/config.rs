//! Arbitrary text as an experiment file and as a world file: parsing and validation must
//! return a value or a one-line error, never panic; an accepted experiment must give
//! episodes and an engine configuration without panicking either.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    match lad::experiment::Experiment::parse(text) {
        Ok(exp) => {
            let _ = exp.engine_config();
            let _ = exp.episode(1, 0);
        }
        Err(e) => assert!(!e.to_string().contains('\n'), "multi-line error: {e}"),
    }
    if let Err(e) = sim_device::world::parse(text, "fuzz.toml") {
        assert!(!e.to_string().contains('\n'), "multi-line error: {e}");
    }
});

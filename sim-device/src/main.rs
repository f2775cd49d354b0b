//! `sim-device`: the emulated robot on a pseudo-terminal.

fn main() {}

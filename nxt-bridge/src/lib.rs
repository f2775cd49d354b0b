#![doc = include_str!("../README.md")]

pub mod emulator;
pub mod lcp;

#![doc = include_str!("../README.md")]

pub mod config;
pub mod emulator;
pub mod lcp;
pub mod robot;
pub mod transport;

pub use config::{BridgeConfig, ConfigError};
pub use robot::NxtRobot;
pub use transport::{send, send_no_reply, BluetoothSerial, BridgeError, Transport, Usb};

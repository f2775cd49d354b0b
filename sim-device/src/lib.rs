//! The emulated robot: exact Eq. 9 physics, a world with obstacles, and a protocol device on a
//! pseudo-terminal.
//!
//! - [`physics`]: the pure simulation ([`Sim`]), used by `sim-device` and by `lad batch`.
//! - [`world`]: the TOML world file (geometry, obstacles, bounds, noise, start pose).

pub mod physics;
pub mod world;

pub use physics::{Geometry, MoveOutcome, Noise, Obstacle, Pose, Sim, World};

//! The emulated robot: exact Eq. 9 physics, a world with obstacles, and a protocol device on a
//! pseudo-terminal.
//!
//! - [`physics`]: the pure simulation ([`Sim`]), used by `sim-device` and by `lad batch`.
//! - [`world`]: the TOML world file (geometry, obstacles, bounds, noise, start pose).
//! - [`device`]: [`SimRobot`], the simulation behind the protocol's `Robot` trait.
//! - [`nxt`]: the emulated LEGO NXT brick (`--personality nxt`) driving the same simulation.
//!
//! The binary serves on a pseudo-terminal with `lad_protocol::pty`.

pub mod device;
pub mod nxt;
pub mod physics;
pub mod world;

pub use device::SimRobot;
pub use physics::{Geometry, MoveOutcome, Noise, Obstacle, Pose, Sim, World};

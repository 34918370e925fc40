//! teleop's control core: the equations, as plain Rust over N joints (structure of arrays),
//! and one binding module that converts at the Python edge (`bindings`, feature `python`).

pub mod estimators;
pub mod guard;
pub mod coupling;
pub mod side;
pub mod state_estimate;

#[cfg(feature = "python")]
mod bindings;
#[cfg(feature = "python")]
mod floor;

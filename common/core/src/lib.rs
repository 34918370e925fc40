//! teleop's control core: the equations, as plain Rust over N joints (structure of arrays),
//! and the binding modules that convert at the Python edge (`bindings` for the control core,
//! `bindings_batch` for the simulated plants and the batch loop, `bindings_codec` for the CAN
//! and wire codecs, `bindings_drive` for a simulated drive's rotor, `bindings_law` for the law's
//! pieces outside a side's step, `bindings_plant` for the coupled arm's joints, `bindings_tick`
//! for a process's tick in one call; feature `python`).

pub mod batch;
pub mod can_drive;
pub mod can_mit;
pub mod can_odrive;
pub mod estimators;
pub mod guard;
pub mod master;
pub mod plant;
pub mod coupling;
pub mod side;
pub mod slave;
pub mod state_estimate;
pub mod wire;

#[cfg(feature = "python")]
mod bindings;
#[cfg(feature = "python")]
mod bindings_batch;
#[cfg(feature = "python")]
mod bindings_codec;
#[cfg(feature = "python")]
mod bindings_drive;
#[cfg(feature = "python")]
mod bindings_law;
#[cfg(feature = "python")]
mod bindings_plant;
#[cfg(feature = "python")]
mod bindings_tick;
#[cfg(feature = "python")]
mod floor;

//! The cargo features this binary was built with, and the error a command gives when
//! it needs one that is off: which feature, and how to rebuild (exit code 2).

use crate::args::InputError;

/// Whether the `remote` feature (Zenoh: remote agents, `bench ipc --transport zenoh`)
/// is compiled in.
pub const REMOTE: bool = cfg!(feature = "remote");

/// Whether the `foxglove` feature (the live view's WebSocket server, `launch
/// --foxglove`) is compiled in.
pub const FOXGLOVE: bool = cfg!(feature = "foxglove");

/// Whether the `mavlink` feature (`agent --shim mavlink`, an autopilot over
/// MAVLink) is compiled in.
pub const MAVLINK: bool = cfg!(feature = "mavlink");

/// The input error for `what`, which needs `feature`.
pub fn missing(feature: &str, what: &str) -> InputError {
    InputError(format!(
        "{what} needs the `{feature}` feature, which this binary was built without; \
         rebuild with `cargo build --release --features {feature}` (or run with \
         `cargo run --release --features {feature} -- …`)"
    ))
}

/// `Ok` when `on`, else the error for `what` needing `feature`.
pub fn require(on: bool, feature: &str, what: &str) -> Result<(), InputError> {
    if on { Ok(()) } else { Err(missing(feature, what)) }
}

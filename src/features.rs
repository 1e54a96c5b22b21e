//! The cargo features this binary was built with, and the error a command gives when
//! it needs one that is off: which feature, and how to rebuild (exit code 2).

use crate::args::InputError;

/// Whether the `remote` feature (Zenoh: remote agents, `bench ipc --transport zenoh`)
/// is on.
pub fn remote() -> bool {
    on(cfg!(feature = "remote"), "remote")
}

/// Whether the `foxglove` feature (the live view's WebSocket server, `launch
/// --foxglove`) is on.
pub fn foxglove() -> bool {
    on(cfg!(feature = "foxglove"), "foxglove")
}

/// Whether the `mavlink` feature (`agent --shim mavlink`, an autopilot over
/// MAVLink) is on.
pub fn mavlink() -> bool {
    on(cfg!(feature = "mavlink"), "mavlink")
}

/// The variable that turns compiled-in features off: a comma-separated list of
/// feature names. A binary built with a feature it names refuses that feature's
/// commands exactly as a binary built without it does, so that the all-features
/// test build (the one CI runs) checks every command's refusal, not only the default
/// build that CI never makes (tests/bad_input.rs).
pub const OFF_VAR: &str = "SWARMLOC_FEATURES_OFF";

/// Whether feature `name` is on: compiled in (`built`) and not named in [`OFF_VAR`].
fn on(built: bool, name: &str) -> bool {
    built && !std::env::var(OFF_VAR).is_ok_and(|v| v.split(',').any(|f| f.trim() == name))
}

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

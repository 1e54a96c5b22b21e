//! The process's one log subscriber, set up in `main`: `tracing` events to stderr
//! (for a role started by `launch`, stderr is its `logs/<role>.log`): this crate's at
//! `info` and above, its dependencies' (iceoryx2 logs on its own) at `warn` (Zenoh's
//! handshake and TLS lines not at all: `default_filter`), unless
//! `RUST_LOG` says otherwise (`RUST_LOG=debug`,
//! `RUST_LOG=swarmloc::runtime::estimator=trace,info`: targets and levels, no regex).
//! With the `remote` feature a second layer reads Zenoh's events about links that did
//! not open, at debug, whatever the filter (`runtime::remote::refusal`).
//! The libraries log nothing; a command's results go to stdout, its one-line error to
//! stderr (`cli::main`).

use tracing_subscriber::filter::{LevelFilter, Targets};
use tracing_subscriber::prelude::*;

/// Who is logging: a process role writes into its log file (with the wall time of
/// each line), a command run by a user writes to a terminal (level and message only).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Audience {
    LogFile,
    Terminal,
}

/// Without `RUST_LOG`: this crate at `info`, everything else at `warn`.
fn default_filter() -> Targets {
    Targets::new()
        .with_target("swarmloc", LevelFilter::INFO)
        // Zenoh's own lines about a link that did not open (a source path of the cargo
        // registry in each, and a hint about file limits that misleads): swarmloc says
        // what they mean once, naming the cause (`runtime::remote::refusal`).
        .with_target("zenoh_transport::unicast::establishment", LevelFilter::OFF)
        .with_target("zenoh_link_tls", LevelFilter::OFF)
        .with_default(LevelFilter::WARN)
}

/// The filter `RUST_LOG` gives, or the default (with a warning when it does not parse).
fn filter() -> Targets {
    match std::env::var("RUST_LOG") {
        Ok(v) if !v.trim().is_empty() => v.parse().unwrap_or_else(|e| {
            // No subscriber exists yet: this is the one message that cannot go
            // through it.
            #[allow(clippy::print_stderr)]
            {
                eprintln!("swarmloc: RUST_LOG={v:?} is not a list of target=level ({e}); using the default");
            }
            default_filter()
        }),
        _ => default_filter(),
    }
}

/// Zenoh's events about links that did not open, whatever the filter says: they are
/// how either end of a link learns why (`runtime::remote::refusal`).
fn capture<S>() -> Option<impl tracing_subscriber::Layer<S>>
where
    S: tracing::Subscriber + for<'a> tracing_subscriber::registry::LookupSpan<'a>,
{
    #[cfg(feature = "remote")]
    {
        use crate::runtime::remote::refusal::Capture;
        Some(Capture.with_filter(Capture::filter()))
    }
    #[cfg(not(feature = "remote"))]
    {
        None::<tracing_subscriber::layer::Identity>
    }
}

/// Installs the subscriber for `audience` (a second call is a no-op).
pub fn init(audience: Audience) {
    let fmt = tracing_subscriber::fmt::layer()
        .with_writer(std::io::stderr)
        .with_target(false);
    let r = match audience {
        Audience::LogFile => tracing_subscriber::registry()
            .with(fmt.with_filter(filter()))
            .with(capture())
            .try_init(),
        Audience::Terminal => tracing_subscriber::registry()
            .with(fmt.without_time().with_filter(filter()))
            .with(capture())
            .try_init(),
    };
    // Already installed (a test calling `cli::run` twice): keep the first.
    drop(r);
}

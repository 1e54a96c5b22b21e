//! The options of the cross-host link, parsed whatever the build: a binary built
//! without the `remote` feature still knows them, and says which feature they need
//! (`crate::features`).

use clap::Args;
use std::path::PathBuf;

/// How a remote agent reaches its ground station.
#[derive(Debug, Clone, Default, Args)]
pub struct RemoteAgentArgs {
    /// Fly from this host over Zenoh: the ground station's endpoint (`launch
    /// --listen`), e.g. `tcp/192.168.1.10:7447` or `tls/ground.example:7447`.
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Option<String>,
    /// A Zenoh configuration file (JSON5) for TLS and user/password authentication;
    /// the endpoint, the mode and scouting are set from the command line over it.
    #[arg(long, value_name = "FILE", requires = "connect")]
    pub zenoh_config: Option<PathBuf>,
    /// How long the agent waits for its ground station (first contact, or after a
    /// lost link) before it gives up with an error (s).
    #[arg(long, value_name = "S", default_value_t = 30.0, requires = "connect")]
    pub link_timeout_s: f64,
}

/// The ground station's side: which agents fly elsewhere and where it listens.
#[derive(Debug, Clone, Default, Args)]
pub struct GroundArgs {
    /// Agent I flies on another host and joins over Zenoh (`swarmloc agent --id I
    /// --connect ENDPOINT`); the launcher relays it to the local services. Repeatable.
    #[arg(long, value_name = "I", requires = "listen")]
    pub remote_agent: Vec<usize>,
    /// The one endpoint the ground station listens on for remote agents, e.g.
    /// `tcp/192.168.1.10:7447` (nothing else: no scouting, no other listener).
    #[arg(long, value_name = "ENDPOINT", requires = "remote_agent")]
    pub listen: Option<String>,
    /// A Zenoh configuration file (JSON5) for TLS and user/password authentication
    /// (README, "Two machines").
    #[arg(long = "zenoh-config", value_name = "FILE", requires = "listen")]
    pub ground_zenoh_config: Option<PathBuf>,
}

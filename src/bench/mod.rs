//! `swarmloc bench`: the transport alone ([`ipc`]: ping-pong over iceoryx2 against a
//! Unix socket; `ipc::over_zenoh`: the Zenoh link of remote agents), a whole swarm's latency ([`latency`]), each with its figure, and the
//! planner's scalable searches against exhaustive search ([`planner`]).

pub mod ipc;
pub mod latency;
pub mod planner;

use crate::args::InputError;
use anyhow::Result;
use ipc::Transport;

/// `swarmloc bench ipc`: iceoryx2 against the socket, or `--transport zenoh` alone.
pub fn run_ipc(args: &ipc::IpcArgs) -> Result<()> {
    let cfg = ipc::IpcConfig::from_args(args)?;
    match (args.transport, &args.listen) {
        #[cfg(feature = "remote")]
        (Some(Transport::Zenoh), Some(listen)) => {
            crate::features::require(
                crate::features::remote(),
                "remote",
                "`bench ipc --transport zenoh`",
            )?;
            ipc::over_zenoh::run(&cfg, listen, args.echo_netns.as_deref())
        }
        #[cfg(not(feature = "remote"))]
        (Some(Transport::Zenoh), Some(_)) => {
            Err(crate::features::missing("remote", "`bench ipc --transport zenoh`").into())
        }
        (None, None) => ipc::run(&cfg),
        _ => Err(InputError(
            "`--transport` takes only `zenoh`, with `--listen` (iceoryx2 and the socket are the default run)"
                .into(),
        )
        .into()),
    }
}

/// `swarmloc bench ipc-echo`: the echo of either.
pub fn ipc_echo(args: &ipc::EchoArgs) -> Result<()> {
    match args.transport {
        #[cfg(feature = "remote")]
        Transport::Zenoh => {
            crate::features::require(
                crate::features::remote(),
                "remote",
                "`bench ipc-echo --transport zenoh`",
            )?;
            ipc::over_zenoh::echo(&args.name)
        }
        #[cfg(not(feature = "remote"))]
        Transport::Zenoh => {
            Err(crate::features::missing("remote", "`bench ipc-echo --transport zenoh`").into())
        }
        _ => ipc::echo(args),
    }
}

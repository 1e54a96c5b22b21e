//! The Zenoh side of a swarm across hosts: the session's configuration and the key
//! expressions. A remote agent and the ground station's bridge (`bridge.rs`) both use
//! it; nothing here knows iceoryx2.
//!
//! Key expressions are the iceoryx2 service names of the run (`swarmloc/<run-id>/…`,
//! `swarmloc_common::wire::names`), so one run's keys never match another's. A
//! pub-sub payload is the wire type's bytes (docs/wire.md, "Payloads"); an event is
//! its id as a little-endian `u64` (8 bytes). Liveliness tokens say who is linked:
//! `swarmloc/<run-id>/ground` (the bridge) and `swarmloc/<run-id>/agent/<i>/link`
//! (remote agent i); a token's disappearance is a lost link.

use crate::args::InputError;
use anyhow::{Result, anyhow};
use std::time::Duration;
use zenoh::Wait;

/// The lease announced to the other side when the configuration file sets none: a
/// link silent that long is closed (a cable pulled, `ip link set … down`), and the
/// agent behind it counts as lost. Zenoh's default is 10 s.
pub const DEFAULT_LEASE: Duration = Duration::from_millis(2000);

/// Zenoh's own default lease (ms), as `get_json` prints it.
const ZENOH_DEFAULT_LEASE_MS: &str = "10000";

/// Which end of the link a session is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum End<'a> {
    /// The ground station: listens on this endpoint only.
    Listen(&'a str),
    /// A remote agent: connects to this endpoint only.
    Connect(&'a str),
}

/// A checked endpoint (`proto/address:port`), or an input error naming it.
pub fn check_endpoint(option: &str, endpoint: &str) -> Result<()> {
    endpoint
        .parse::<zenoh::config::EndPoint>()
        .map(|_| ())
        .map_err(|e| InputError(format!("`{option}` is not a Zenoh endpoint ({endpoint:?}): {e}")).into())
}

/// The session's configuration: the file's (if any), then what this end must be
/// whatever the file says: a peer on exactly one endpoint, no multicast or gossip
/// scouting (nothing goes looking beyond the given endpoint), and the lease of
/// [`DEFAULT_LEASE`] unless the file sets another than Zenoh's default.
pub fn config(file: Option<&std::path::Path>, end: End) -> Result<zenoh::Config> {
    let mut c = match file {
        Some(f) => zenoh::Config::from_file(f).map_err(|e| {
            InputError(format!(
                "the Zenoh config {} cannot be used: {}",
                f.display(),
                e.to_string().replace('\n', " ")
            ))
        })?,
        None => zenoh::Config::default(),
    };
    // A file that leaves Zenoh's default lease (10 s) gets the shorter one.
    let lease_set = c
        .get_json("transport/link/tx/lease")
        .is_ok_and(|v| v.trim() != ZENOH_DEFAULT_LEASE_MS);
    let set = |c: &mut zenoh::Config, key: &str, value: String| {
        c.insert_json5(key, &value)
            .map_err(|e| anyhow!("failed to set the Zenoh option {key} = {value}: {e}"))
    };
    set(&mut c, "mode", "\"peer\"".into())?;
    set(&mut c, "scouting/multicast/enabled", "false".into())?;
    set(&mut c, "scouting/gossip/enabled", "false".into())?;
    match end {
        End::Listen(ep) => {
            check_endpoint("--listen", ep)?;
            set(&mut c, "listen/endpoints", format!("[{}]", json_str(ep)))?;
            set(&mut c, "connect/endpoints", "[]".into())?;
        }
        End::Connect(ep) => {
            check_endpoint("--connect", ep)?;
            set(&mut c, "connect/endpoints", format!("[{}]", json_str(ep)))?;
            set(&mut c, "listen/endpoints", "[]".into())?;
            // Retry for ever (a restarted ground station, a restored link), at most
            // a second apart.
            set(&mut c, "connect/timeout_ms", "-1".into())?;
            set(&mut c, "connect/exit_on_failure", "false".into())?;
            set(
                &mut c,
                "connect/retry",
                r#"{"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}"#.into(),
            )?;
        }
    }
    if !lease_set {
        set(
            &mut c,
            "transport/link/tx/lease",
            DEFAULT_LEASE.as_millis().to_string(),
        )?;
    }
    Ok(c)
}

/// A JSON string literal.
fn json_str(s: &str) -> String {
    serde_json::Value::String(s.to_string()).to_string()
}

/// Opens the session (the ground station's fails at once when it cannot listen).
pub fn open(config: zenoh::Config, end: End) -> Result<zenoh::Session> {
    zenoh::open(config).wait().map_err(|e| {
        let what = match end {
            End::Listen(ep) => format!("failed to listen on {ep}"),
            End::Connect(ep) => format!("failed to open the link to {ep}"),
        };
        anyhow!("{what}: {}", e.to_string().replace('\n', " "))
    })
}

/// A publisher on `key` as both ends of the link declare theirs: blocking on
/// congestion (a message is never dropped) and sent at once (no batching).
pub fn publisher(session: &zenoh::Session, key: String) -> Result<zenoh::pubsub::Publisher<'static>> {
    session
        .declare_publisher(key)
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .express(true)
        .wait()
        .map_err(|e| anyhow!("failed to declare a publisher: {e}"))
}

/// The bytes of an event.
pub fn event_bytes(id: usize) -> [u8; 8] {
    (id as u64).to_le_bytes()
}

/// An event's id from its bytes, or `None` when they are not 8.
pub fn event_id(bytes: &[u8]) -> Option<usize> {
    let b: [u8; 8] = bytes.try_into().ok()?;
    usize::try_from(u64::from_le_bytes(b)).ok()
}

/// A wire type from its bytes, or why not (the size is all that can be wrong here: the
/// receivers validate the fields).
pub fn decode<T: bytemuck::Pod>(what: &str, bytes: &[u8]) -> Result<T, String> {
    bytemuck::try_pod_read_unaligned(bytes).map_err(|_| {
        format!(
            "{what} of {} bytes, expected {}",
            bytes.len(),
            std::mem::size_of::<T>()
        )
    })
}

/// The liveliness token of the ground station of `run_id`.
pub fn ground_token(run_id: &str) -> String {
    format!("swarmloc/{run_id}/ground")
}

/// The liveliness token of remote agent `i` of `run_id`.
pub fn agent_token(run_id: &str, i: usize) -> String {
    format!("swarmloc/{run_id}/agent/{i}/link")
}

/// Every remote agent's token, for the bridge's liveliness subscriber.
pub fn agent_tokens(run_id: &str) -> String {
    format!("swarmloc/{run_id}/agent/*/link")
}

/// Agent i's index from a key `swarmloc/<run-id>/agent/<i>/<tail>` of `run_id`, and
/// the tail.
pub fn agent_key<'k>(run_id: &str, key: &'k str) -> Option<(usize, &'k str)> {
    let rest = key
        .strip_prefix("swarmloc/")?
        .strip_prefix(run_id)?
        .strip_prefix("/agent/")?;
    let (i, tail) = rest.split_once('/')?;
    Some((i.parse().ok()?, tail))
}

#[cfg(test)]
mod tests {
    use super::*;
    use swarmloc_common::wire::{self, names};

    #[test]
    fn agent_keys_are_parsed_only_for_their_run() {
        let run = "12-ab";
        assert_eq!(agent_key(run, &names::sample(run, 3)), Some((3, "sample")));
        assert_eq!(agent_key(run, &names::truth(run, 0)), Some((0, "truth")));
        assert_eq!(agent_key(run, &agent_token(run, 7)), Some((7, "link")));
        assert_eq!(agent_key(run, &names::sample("12-abc", 3)), None);
        assert_eq!(agent_key(run, &names::sample("12", 3)), None);
        assert_eq!(agent_key(run, "swarmloc/12-ab/agent/x/sample"), None);
        assert_eq!(agent_key(run, &names::control(run)), None);
    }

    #[test]
    fn events_and_payloads_round_trip_and_wrong_sizes_are_named() {
        assert_eq!(event_id(&event_bytes(wire::lifecycle::STOP)), Some(2));
        assert_eq!(event_id(&[1, 2, 3]), None);
        let s = wire::AgentSample::new(4, 1, 0.01, 2.5, 99);
        let back: wire::AgentSample = decode("a sample", bytemuck::bytes_of(&s)).unwrap();
        assert_eq!(back, s);
        let e = decode::<wire::AgentSample>("a sample", &[0u8; 39]).unwrap_err();
        assert_eq!(e, "a sample of 39 bytes, expected 40");
    }

    #[test]
    fn a_session_config_pins_one_endpoint_and_no_scouting() {
        let c = config(None, End::Listen("tcp/127.0.0.1:7447")).unwrap();
        assert_eq!(
            c.get_json("listen/endpoints").unwrap(),
            r#"["tcp/127.0.0.1:7447"]"#
        );
        assert_eq!(c.get_json("scouting/multicast/enabled").unwrap(), "false");
        assert_eq!(c.get_json("scouting/gossip/enabled").unwrap(), "false");
        assert_eq!(c.get_json("transport/link/tx/lease").unwrap(), "2000");
        let c = config(None, End::Connect("tcp/10.0.0.1:1234")).unwrap();
        assert_eq!(
            c.get_json("connect/endpoints").unwrap(),
            r#"["tcp/10.0.0.1:1234"]"#
        );
        assert_eq!(c.get_json("listen/endpoints").unwrap(), "[]");
        let e = config(None, End::Listen("nonsense")).unwrap_err();
        assert!(
            e.to_string().contains("`--listen` is not a Zenoh endpoint"),
            "{e}"
        );
    }
}

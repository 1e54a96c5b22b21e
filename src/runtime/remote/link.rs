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
        Some(f) => {
            let mut c = zenoh::Config::from_file(f).map_err(|e| {
                InputError(format!(
                    "the Zenoh config {} cannot be used: {}",
                    f.display(),
                    user_message(&e.to_string())
                ))
            })?;
            resolve_paths(&mut c, f)?;
            c
        }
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

/// The file names a Zenoh configuration may hold (TLS certificates and keys, the
/// user/password dictionary, the public-key files): each one given as a relative path
/// is resolved against the configuration file's directory, not the working directory.
pub const PATH_KEYS: [&str; 9] = [
    "transport/link/tls/root_ca_certificate",
    "transport/link/tls/listen_certificate",
    "transport/link/tls/listen_private_key",
    "transport/link/tls/connect_certificate",
    "transport/link/tls/connect_private_key",
    "transport/auth/usrpwd/dictionary_file",
    "transport/auth/pubkey/public_key_file",
    "transport/auth/pubkey/private_key_file",
    "transport/auth/pubkey/known_keys_file",
];

/// Makes every relative path of [`PATH_KEYS`] in `c` relative to `file`'s directory.
fn resolve_paths(c: &mut zenoh::Config, file: &std::path::Path) -> Result<()> {
    let dir = file.parent().unwrap_or(std::path::Path::new(""));
    for key in PATH_KEYS {
        let Ok(v) = c.get_json(key) else { continue };
        let Ok(serde_json::Value::String(p)) = serde_json::from_str::<serde_json::Value>(&v) else {
            continue;
        };
        if p.is_empty() {
            continue;
        }
        let path = std::path::Path::new(&p);
        let resolved = if path.is_absolute() {
            path.to_path_buf()
        } else {
            dir.join(path)
        };
        if !resolved.is_file() {
            return Err(InputError(format!(
                "the Zenoh config {} names {key} = {p:?}, but {} is not a file (relative paths are relative to \
                 the config file's directory)",
                file.display(),
                resolved.display()
            ))
            .into());
        }
        c.insert_json5(key, &json_str(&resolved.to_string_lossy()))
            .map_err(|e| {
                anyhow!(
                    "failed to set the Zenoh option {key}: {}",
                    user_message(&e.to_string())
                )
            })?;
    }
    Ok(())
}

/// A Zenoh error's text as a user reads it: one line, without the source locations
/// Zenoh's errors carry (`at /root/.cargo/registry/src/…/usrpwd.rs:76.`), which name
/// a file in the build machine's cargo registry and nothing about the problem.
pub fn user_message(text: &str) -> String {
    let one_line = text.replace('\n', " ");
    let mut out = String::with_capacity(one_line.len());
    let mut rest = one_line.as_str();
    while let Some(k) = rest.find(" at ") {
        let (before, after) = rest.split_at(k);
        let tail = &after[4..];
        let end = tail.find(char::is_whitespace).unwrap_or(tail.len());
        let token = tail[..end].trim_end_matches(['.', ',', ')']);
        let is_location = token.rsplit_once(':').is_some_and(|(file, line)| {
            file.ends_with(".rs") && !line.is_empty() && line.bytes().all(|b| b.is_ascii_digit())
        });
        out.push_str(before);
        if is_location {
            // Drop " at FILE.rs:LINE" and keep what followed it (a bracket; a period
            // unless one ends the text before).
            rest = &tail[token.len()..];
            if out.ends_with('.') {
                rest = rest.strip_prefix('.').unwrap_or(rest);
            }
        } else {
            out.push_str(" at ");
            rest = tail;
        }
    }
    out.push_str(rest);
    out.trim().to_string()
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
        anyhow!("{what}: {}", user_message(&e.to_string()))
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
        .map_err(|e| anyhow!("failed to declare a publisher: {}", user_message(&e.to_string())))
}

/// What a plain TCP connection to an endpoint's address finds (`tcp/` and `tls/`
/// endpoints both run over TCP): the one thing a remote end can learn about a ground
/// station it has no Zenoh session with, since Zenoh retries a refused or failed
/// connection without saying why.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Reach {
    /// The connection opened: a process listens there (so a session that does not
    /// open was refused by it: authentication or TLS).
    Listening,
    /// Refused: the host answered, nothing listens on that port.
    Refused,
    /// No route to the host or its network (the error says which).
    Unreachable(String),
    /// No answer in time: a host that is down, or a firewall that drops.
    TimedOut,
    /// Not known: the address does not resolve, or another error (it says which).
    Unknown(String),
}

impl Reach {
    /// One clause for an error message: what was found at `endpoint`.
    pub fn explain(&self, endpoint: &str) -> String {
        match self {
            Reach::Listening => format!(
                "a process listens at {endpoint} but no Zenoh session opened: the ground station refused this end \
                 (a wrong user name or password, a certificate authority it does not trust, or `tcp/` against a \
                 `tls/` listener: README, \"Troubleshooting a link\")"
            ),
            Reach::Refused => format!(
                "connection refused at {endpoint}: nothing listens there (the launcher is not started, has ended, \
                 or listens on another address)"
            ),
            Reach::Unreachable(e) => format!("{endpoint} is unreachable ({e})"),
            Reach::TimedOut => format!(
                "no answer from {endpoint} within {} s (its host is down, or a firewall drops the connection)",
                PROBE_TIMEOUT.as_secs_f64()
            ),
            Reach::Unknown(e) => format!("{endpoint}: {e}"),
        }
    }
}

/// How long [`reach`] waits for a TCP connection.
pub const PROBE_TIMEOUT: Duration = Duration::from_millis(500);

/// Opens (and closes at once) a TCP connection to `endpoint`'s address, at most
/// [`PROBE_TIMEOUT`]: whether anything listens there, and if not why.
pub fn reach(endpoint: &str) -> Reach {
    use std::net::ToSocketAddrs;
    let Ok(ep) = endpoint.parse::<zenoh::config::EndPoint>() else {
        return Reach::Unknown("not a Zenoh endpoint".into());
    };
    let proto = ep.protocol();
    if !matches!(proto.as_str(), "tcp" | "tls") {
        return Reach::Unknown(format!("a {} endpoint cannot be probed", proto.as_str()));
    }
    let addr = ep.address();
    let addrs = match addr.as_str().to_socket_addrs() {
        Ok(a) => a.collect::<Vec<_>>(),
        Err(e) => return Reach::Unknown(format!("{} does not resolve: {e}", addr.as_str())),
    };
    let Some(a) = addrs.first() else {
        return Reach::Unknown(format!("{} resolves to no address", addr.as_str()));
    };
    match std::net::TcpStream::connect_timeout(a, PROBE_TIMEOUT) {
        Ok(_) => Reach::Listening,
        Err(e) => match e.kind() {
            std::io::ErrorKind::ConnectionRefused => Reach::Refused,
            std::io::ErrorKind::TimedOut | std::io::ErrorKind::WouldBlock => Reach::TimedOut,
            std::io::ErrorKind::HostUnreachable | std::io::ErrorKind::NetworkUnreachable => {
                Reach::Unreachable(e.to_string())
            }
            _ => Reach::Unknown(e.to_string()),
        },
    }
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

/// A link's identity as Zenoh gives it: its session's ZID, as Zenoh prints it (lower
/// case hex). The ground station binds each remote agent index to one of these at a
/// time (`binding`); the agent names it in its token's key and attaches it to every
/// message it publishes ([`attachment`]).
pub fn link_id(session: &zenoh::Session) -> String {
    session.zid().to_string()
}

/// The liveliness token a remote agent that reports its own start (a MAVLink vehicle
/// with `--mavlink-start fix`) declares, for its link `link` (its [`link_id`]), before
/// its link token and for as long as it runs: when the bridge grants that link the
/// agent, it looks for this token and then holds the agent's start port, as a local
/// agent holds its own (docs/wire.md, "The start message"). Its start goes on
/// `names::start` with the link attached, as its samples.
pub fn start_port_token(run_id: &str, i: usize, link: &str) -> String {
    format!("swarmloc/{run_id}/agent/{i}/start-port/{link}")
}

/// The liveliness token by which the link `link` (its [`link_id`]) claims remote agent
/// `i` of `run_id`: its ready event once the ground station grants the claim.
pub fn agent_token(run_id: &str, i: usize, link: &str) -> String {
    format!("swarmloc/{run_id}/agent/{i}/link/{link}")
}

/// Every remote agent's token, for the bridge's liveliness subscriber (`**` so that a
/// token without a link id, `agent/<i>/link`, is seen and refused by name).
pub fn agent_tokens(run_id: &str) -> String {
    format!("swarmloc/{run_id}/agent/*/link/**")
}

/// Where the ground station tells the link `link` what became of its claim on agent
/// `i` ([`Verdict`]); only that link subscribes to it.
pub fn verdict_key(run_id: &str, i: usize, link: &str) -> String {
    format!("swarmloc/{run_id}/agent/{i}/link/{link}/verdict")
}

/// What the ground station answers a link's claim on an agent index.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Verdict {
    /// The link holds the index: it may fly.
    Granted,
    /// Another link holds it: the one line that says who and since when.
    Refused(String),
}

impl Verdict {
    const GRANTED: &'static str = "granted";
    const REFUSED: &'static str = "refused: ";

    /// Its bytes on the wire: UTF-8 `granted`, or `refused: ` and the line.
    pub fn bytes(&self) -> Vec<u8> {
        match self {
            Verdict::Granted => Self::GRANTED.as_bytes().to_vec(),
            Verdict::Refused(line) => format!("{}{line}", Self::REFUSED).into_bytes(),
        }
    }

    /// A verdict from its bytes, or what is wrong with them.
    pub fn parse(bytes: &[u8]) -> Result<Self, String> {
        let text = std::str::from_utf8(bytes)
            .map_err(|_| format!("a verdict of {} bytes that are not UTF-8", bytes.len()))?;
        if text == Self::GRANTED {
            Ok(Verdict::Granted)
        } else if let Some(line) = text.strip_prefix(Self::REFUSED) {
            Ok(Verdict::Refused(line.to_string()))
        } else {
            Err(format!(
                "a verdict that is neither `granted` nor `refused: …`: {text:?}"
            ))
        }
    }
}

/// The attachment of every message a remote agent publishes on its `agent/<i>/…` keys:
/// its [`link_id`], so the bridge relays only the messages of the link that holds `i`.
pub fn attachment(link: &str) -> Vec<u8> {
    link.as_bytes().to_vec()
}

/// The link id an attachment names, if it is one (UTF-8, hex digits only, 1 to 32).
pub fn attached_link(bytes: &[u8]) -> Option<String> {
    let text = std::str::from_utf8(bytes).ok()?;
    (!text.is_empty() && text.len() <= 32 && text.bytes().all(|b| b.is_ascii_hexdigit()))
        .then(|| text.to_string())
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
        assert_eq!(
            agent_key(run, &agent_token(run, 7, "1f2e")),
            Some((7, "link/1f2e"))
        );
        assert_eq!(
            agent_key(run, &verdict_key(run, 7, "1f2e")),
            Some((7, "link/1f2e/verdict"))
        );
        assert_eq!(agent_key(run, &names::sample("12-abc", 3)), None);
        assert_eq!(agent_key(run, &names::sample("12", 3)), None);
        assert_eq!(agent_key(run, "swarmloc/12-ab/agent/x/sample"), None);
        assert_eq!(agent_key(run, &names::control(run)), None);
    }

    #[test]
    fn verdicts_and_link_ids_round_trip_and_anything_else_is_named() {
        for v in [
            Verdict::Granted,
            Verdict::Refused(
                "agent 2 is already linked from tcp/1.2.3.4:5 since tick 0; refused tcp/1.2.3.4:6".into(),
            ),
        ] {
            assert_eq!(Verdict::parse(&v.bytes()), Ok(v));
        }
        assert_eq!(
            Verdict::parse(b"maybe"),
            Err("a verdict that is neither `granted` nor `refused: …`: \"maybe\"".into())
        );
        assert_eq!(
            Verdict::parse(&[0xff, 0xfe]),
            Err("a verdict of 2 bytes that are not UTF-8".into())
        );
        assert_eq!(
            attached_link(&attachment("ce784b56b13c7e0f91aaa69352f0b837")),
            Some("ce784b56b13c7e0f91aaa69352f0b837".into())
        );
        for bad in [&b""[..], b"not-hex", &[b'a'; 33], &[0xff]] {
            assert_eq!(attached_link(bad), None, "{bad:?}");
        }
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
    fn source_locations_are_cut_from_zenoh_errors() {
        assert_eq!(
            user_message(
                "Invalid user-password dictionary file: No such file or directory (os error 2) at \
                 /root/.cargo/registry/src/index.crates.io-1949cf8c6b5b557f/zenoh-transport-1.10.2/src/unicast/\
                 establishment/ext/auth/usrpwd.rs:76."
            ),
            "Invalid user-password dictionary file: No such file or directory (os error 2)."
        );
        assert_eq!(
            user_message("gone (os error 2). at src/a.rs:7."),
            "gone (os error 2)."
        );
        assert_eq!(user_message("a\nb at c.rs:1, d at home"), "a b, d at home");
        assert_eq!(
            user_message("listening at tcp/1.2.3.4:5"),
            "listening at tcp/1.2.3.4:5"
        );
    }

    #[test]
    fn relative_paths_in_a_config_file_are_relative_to_the_file() {
        let d = tempfile::tempdir().unwrap();
        let f = d.path().join("ground.json5");
        let key = tempfile::NamedTempFile::new().unwrap();
        let key_path = key.path().to_string_lossy().into_owned();
        std::fs::create_dir(d.path().join("sub")).unwrap();
        for name in ["ground.pem", "sub/users.txt"] {
            std::fs::write(d.path().join(name), "x").unwrap();
        }
        std::fs::write(
            &f,
            format!(
                r#"{{ transport: {{ link: {{ tls: {{ listen_certificate: "ground.pem", listen_private_key: {key_path:?} }} }},
                    auth: {{ usrpwd: {{ dictionary_file: "sub/users.txt" }} }} }} }}"#
            ),
        )
        .unwrap();
        let c = config(Some(&f), End::Listen("tls/127.0.0.1:7447")).unwrap();
        let get = |k: &str| serde_json::from_str::<String>(&c.get_json(k).unwrap()).unwrap();
        assert_eq!(
            get("transport/link/tls/listen_certificate"),
            d.path().join("ground.pem").to_string_lossy()
        );
        assert_eq!(get("transport/link/tls/listen_private_key"), key_path);
        assert_eq!(
            get("transport/auth/usrpwd/dictionary_file"),
            d.path().join("sub/users.txt").to_string_lossy()
        );
        // A file that is not there is named, with where it was looked for.
        std::fs::remove_file(d.path().join("sub/users.txt")).unwrap();
        let e = config(Some(&f), End::Listen("tls/127.0.0.1:7447"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("transport/auth/usrpwd/dictionary_file = \"sub/users.txt\"")
                && e.contains("is not a file"),
            "{e}"
        );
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

//! Why a Zenoh link did not open, as each end can know it. Zenoh 1.x tells neither
//! end through its API: the listener drops a refused session without a callback, and
//! a connecting end with `connect/timeout_ms = -1` retries in the background without
//! returning an error. What each end knows is in Zenoh's own log events: at the
//! listener, the handshake's error (`zenoh_transport::unicast::establishment`: "UsrPwd
//! extension - Recv OpenSyn. Invalid password.") and the TLS acceptor's
//! (`zenoh_link_tls`: "received corrupt message of type InvalidContentType", "received
//! fatal alert: UnknownCA"); at the connecting end, each retry's error
//! (`zenoh::net::runtime::orchestrator`: "Unable to connect to configured peer …!
//! Received a close message (reason GENERIC) in response to an OpenSyn", "invalid peer
//! certificate: UnknownIssuer").
//!
//! [`Capture`] is a `tracing` layer (installed by `crate::log` in every process) that
//! reads only those events, whatever `RUST_LOG` says, and keeps what they say per
//! [`Refusal`] kind; [`classify`] is the pure part. The texts are Zenoh 1.10's (not an
//! API): a text this does not know is kept as [`Refusal::Other`] with Zenoh's words, so
//! a newer Zenoh degrades to quoting, never to silence.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::sync::Mutex;
use tracing::field::{Field, Visit};
use tracing_subscriber::filter::{LevelFilter, Targets};
use tracing_subscriber::layer::Context;

/// What one end found when a link did not open.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Refusal {
    // Seen by the ground station (the listener).
    /// A known user name with the wrong password.
    WrongPassword,
    /// A user name the dictionary does not have.
    UnknownUser,
    /// An agent that gave no user name and password while this listener asks for them.
    NoCredentials,
    /// Bytes that are not TLS on a `tls/` listener: an agent connecting with `tcp/`.
    NotTls,
    /// The agent aborted the TLS handshake: it does not trust this listener's
    /// certificate (not signed by the CA it has, or not for the address it dialled).
    CertificateRejectedByAgent,
    /// Any other failed TLS handshake (its text is kept).
    TlsHandshake,
    // Seen by a remote agent (the connecting end).
    /// The ground station closed the handshake at the credentials step.
    CredentialsRefused,
    /// This agent does not trust the ground station's certificate.
    UntrustedCertificate,
    /// The listener answered the Zenoh handshake with something that is not Zenoh
    /// (a `tls/` listener to a `tcp/` endpoint), or closed it without a reason.
    NotZenoh,
    /// A failure Zenoh logged that this module does not know: its words.
    Other,
}

impl Refusal {
    /// What it means, for a user: one clause.
    pub fn explain(self) -> &'static str {
        match self {
            Refusal::WrongPassword => {
                "a wrong password (the user name is in `transport/auth/usrpwd/dictionary_file`, the password is not)"
            }
            Refusal::UnknownUser => "a user name that `transport/auth/usrpwd/dictionary_file` does not have",
            Refusal::NoCredentials => {
                "no user name and password (the agent's config has no `transport/auth/usrpwd` user and password)"
            }
            Refusal::NotTls => {
                "a connection that does not speak TLS to this `tls/` listener (an agent connecting with `tcp/`)"
            }
            Refusal::CertificateRejectedByAgent => {
                "the agent aborted TLS: it does not trust this ground station's certificate (its \
                 `root_ca_certificate` is not the CA that signed it, or the certificate is not for the address \
                 the agent dialled)"
            }
            Refusal::TlsHandshake => "a TLS handshake that failed",
            Refusal::CredentialsRefused => {
                "the ground station refused this agent's user name or password (`transport/auth/usrpwd`)"
            }
            Refusal::UntrustedCertificate => {
                "this agent does not trust the ground station's certificate (`transport/link/tls/root_ca_certificate` \
                 is missing or is not the CA that signed it, or the certificate is not for this address)"
            }
            Refusal::NotZenoh => {
                "the ground station's end did not answer the Zenoh handshake (a `tls/` listener dialled with \
                 `tcp/`?)"
            }
            Refusal::Other => "a failure Zenoh reported",
        }
    }

    /// Whether the listener sees this one (the others are the connecting end's).
    pub fn at_listener(self) -> bool {
        matches!(
            self,
            Refusal::WrongPassword
                | Refusal::UnknownUser
                | Refusal::NoCredentials
                | Refusal::NotTls
                | Refusal::CertificateRejectedByAgent
                | Refusal::TlsHandshake
        )
    }
}

/// The log events [`classify`] reads: their targets, and the level they come at.
const LISTENER_TARGETS: [&str; 2] = ["zenoh_transport::unicast::establishment", "zenoh_link_tls"];
const CONNECTOR_TARGET: &str = "zenoh::net::runtime::orchestrator";

/// What a Zenoh log event of `target` saying `text` tells about a link that did not
/// open, if anything: the kind and Zenoh's own words (one line, without source
/// locations).
pub fn classify(target: &str, text: &str) -> Option<(Refusal, String)> {
    let words = crate::runtime::remote::link::user_message(text);
    let has = |s: &str| text.contains(s);
    let kind = if target.starts_with(CONNECTOR_TARGET) {
        if !has("Unable to connect to configured peer") {
            return None;
        }
        if has("invalid peer certificate") || has("UnknownIssuer") || has("NotValidForName") {
            Refusal::UntrustedCertificate
        } else if has("in response to an OpenSyn") || has("in response to an InitSyn") {
            Refusal::CredentialsRefused
        } else if has("Connection refused") || has("connection refused") {
            // Nothing listens: the agent's probe says so in its own words.
            return None;
        } else if has("Received an invalid message")
            || has("early eof")
            || has("Connection reset")
            || has("unexpected end of file")
            || has("Read error")
            || has("InvalidContentType")
        {
            Refusal::NotZenoh
        } else {
            Refusal::Other
        }
    } else if LISTENER_TARGETS.iter().any(|t| target.starts_with(t)) {
        if has("UsrPwd extension") {
            if has("Invalid password") {
                Refusal::WrongPassword
            } else if has("Invalid user") {
                Refusal::UnknownUser
            } else if has("Expected extension") {
                Refusal::NoCredentials
            } else {
                return None;
            }
        } else if target.starts_with("zenoh_link_tls") {
            if has("handshake eof") {
                // A connection closed before any TLS: an agent's port probe
                // (`link::reach`), nothing refused.
                return None;
            } else if has("corrupt message") || has("InvalidContentType") || has("InvalidMessage") {
                Refusal::NotTls
            } else if has("received fatal alert") {
                Refusal::CertificateRejectedByAgent
            } else if has("TLS handshake")
                || has("tls handshake")
                || has("Hint: increase the system open file limit")
            {
                Refusal::TlsHandshake
            } else {
                return None;
            }
        } else {
            return None;
        }
    } else {
        return None;
    };
    Some((kind, zenoh_words(&words)))
}

/// Zenoh's words, shortened to what they say: without the accept loop's hint about
/// file limits (it misleads here), the retry's preamble and period, and the link's
/// debug dump after " on:".
fn zenoh_words(words: &str) -> String {
    let mut w = words.replace(" Hint: increase the system open file limit.", "");
    if let Some((_, rest)) = w.split_once("! ") {
        w = rest.to_string();
    }
    for cut in [" on: ", " on ", ". Retry in", " Retry in"] {
        if let Some((head, _)) = w.split_once(cut) {
            w = head.to_string();
        }
    }
    let w = w.trim().trim_end_matches('.').to_string();
    format!("{w}.")
}

/// Per kind: how many times, and Zenoh's words the last time.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Seen {
    pub count: u64,
    pub last: String,
    /// Whether [`take_new`] has reported it.
    reported: bool,
}

static SEEN: Mutex<BTreeMap<Refusal, Seen>> = Mutex::new(BTreeMap::new());

fn record(kind: Refusal, words: String) {
    let mut g = SEEN.lock().unwrap_or_else(|e| e.into_inner());
    let e = g.entry(kind).or_default();
    e.count += 1;
    e.last = words;
}

/// Every refusal this process's Zenoh has logged so far, by kind.
pub fn seen() -> BTreeMap<Refusal, Seen> {
    SEEN.lock().unwrap_or_else(|e| e.into_inner()).clone()
}

/// The kinds seen since the last call (each once), for a one-line warning each.
pub fn take_new() -> Vec<(Refusal, Seen)> {
    let mut g = SEEN.lock().unwrap_or_else(|e| e.into_inner());
    g.iter_mut()
        .filter(|(_, s)| !s.reported)
        .map(|(k, s)| {
            s.reported = true;
            (*k, s.clone())
        })
        .collect()
}

/// The refusals of `side` (the listener's, or the connecting end's) as one clause:
/// "refused 3 link(s): a wrong password (…) [Zenoh: …]; …", or `None` if there were none.
pub fn summary(listener: bool) -> Option<String> {
    let seen = seen();
    let parts: Vec<String> = seen
        .iter()
        .filter(|(k, _)| k.at_listener() == listener || **k == Refusal::Other && !listener)
        .map(|(k, s)| {
            let mut p = format!("{} time(s) {}", s.count, k.explain());
            let _ = write!(p, " [Zenoh: {}]", s.last);
            p
        })
        .collect();
    (!parts.is_empty()).then(|| parts.join("; "))
}

/// The `tracing` layer that feeds [`classify`] (see the module's documentation).
pub struct Capture;

impl Capture {
    /// The events it needs, whatever the process's own filter: Zenoh logs these at
    /// debug (the handshake, the retries) and warn (TLS).
    pub fn filter() -> Targets {
        Targets::new()
            .with_target(LISTENER_TARGETS[0], LevelFilter::DEBUG)
            .with_target(LISTENER_TARGETS[1], LevelFilter::DEBUG)
            .with_target(CONNECTOR_TARGET, LevelFilter::DEBUG)
    }
}

/// An event's message (and any other field) as text.
struct Text(String);

impl Visit for Text {
    fn record_debug(&mut self, field: &Field, value: &dyn std::fmt::Debug) {
        if field.name() == "message" {
            let _ = write!(self.0, "{value:?}");
        } else {
            let _ = write!(self.0, " {}={value:?}", field.name());
        }
    }

    fn record_str(&mut self, field: &Field, value: &str) {
        if field.name() == "message" {
            self.0.push_str(value);
        } else {
            let _ = write!(self.0, " {}={value}", field.name());
        }
    }
}

impl<S: tracing::Subscriber> tracing_subscriber::Layer<S> for Capture {
    fn on_event(&self, event: &tracing::Event<'_>, _ctx: Context<'_, S>) {
        let mut t = Text(String::new());
        event.record(&mut t);
        if let Some((kind, words)) = classify(event.metadata().target(), &t.0) {
            record(kind, words);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zenoh_1_10_texts_are_classified_on_each_side() {
        let acc = "zenoh_transport::unicast::establishment::accept";
        let tls = "zenoh_link_tls::unicast";
        let orch = "zenoh::net::runtime::orchestrator";
        let c = |t, s| classify(t, s).map(|(k, _)| k);
        assert_eq!(
            c(
                acc,
                "UsrPwd extension - Recv OpenSyn. Invalid password. at /root/.cargo/registry/src/x/usrpwd.rs:424."
            ),
            Some(Refusal::WrongPassword)
        );
        assert_eq!(
            c(acc, "UsrPwd extension - Recv OpenSyn. Invalid user."),
            Some(Refusal::UnknownUser)
        );
        assert_eq!(
            c(acc, "UsrPwd extension - Recv InitSyn. Expected extension."),
            Some(Refusal::NoCredentials)
        );
        assert_eq!(
            c(
                tls,
                "received corrupt message of type InvalidContentType. Hint: increase the system open file limit."
            ),
            Some(Refusal::NotTls)
        );
        assert_eq!(
            c(
                tls,
                "received fatal alert: UnknownCA. Hint: increase the system open file limit."
            ),
            Some(Refusal::CertificateRejectedByAgent)
        );
        assert_eq!(
            c(
                orch,
                "Unable to connect to configured peer tls/1.2.3.4:7447! invalid peer certificate: UnknownIssuer. Retry in 1s."
            ),
            Some(Refusal::UntrustedCertificate)
        );
        assert_eq!(
            c(
                orch,
                "Unable to connect to configured peer tcp/1.2.3.4:7447! Received a close message (reason GENERIC) in \
                 response to an OpenSyn on: x. Retry in 1s."
            ),
            Some(Refusal::CredentialsRefused)
        );
        assert_eq!(
            c(
                orch,
                "Unable to connect to configured peer tcp/1.2.3.4:1! Connection refused (os error 111)"
            ),
            None
        );
        assert_eq!(
            c(orch, "Successfully connected to configured peer tcp/1.2.3.4:1"),
            None
        );
        assert_eq!(c("zenoh::session", "Invalid password"), None);
        // An agent's port probe is not a refusal.
        assert_eq!(
            c(
                tls,
                "tls handshake eof. Hint: increase the system open file limit."
            ),
            None
        );
        // The misleading hint goes, and so do source locations and the link's dump.
        let (_, w) = classify(
            tls,
            "received fatal alert: UnknownCA. Hint: increase the system open file limit.",
        )
        .unwrap();
        assert_eq!(w, "received fatal alert: UnknownCA.");
        let (_, w) = classify(
            orch,
            "Unable to connect to configured peer tls/1.2.3.4:7447! Received a close message (reason GENERIC) in \
             response to an OpenSyn on: TransportLinkUnicast { link: Link { src: tls/1.2.3.4:1 } } at /x/open.rs:526.. \
             Retry in 1s.",
        )
        .unwrap();
        assert_eq!(
            w,
            "Received a close message (reason GENERIC) in response to an OpenSyn."
        );
        let (_, w) = classify(
            acc,
            "UsrPwd extension - Recv OpenSyn. Invalid password. at /x/usrpwd.rs:424.",
        )
        .unwrap();
        assert!(!w.contains(".rs"), "{w}");
    }
}

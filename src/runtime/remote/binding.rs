//! Which live link holds each remote agent index: the ground station's rule that one
//! index is one aircraft. Locally iceoryx2 gives each agent's sample service one
//! publisher; across hosts this does the same for Zenoh links.
//!
//! A link is what Zenoh gives: its session's ZID (`link::link_id`) and the address the
//! ground station sees it at (`tcp/10.0.0.7:41234`, from `SessionInfo::links`). The
//! first link whose claim on agent i arrives (its liveliness token
//! `agent/<i>/link/<zid>`) holds i; another link claiming i while it is held is
//! refused at once with one line, and waits: when the holder's link closes (the process
//! ended, or the link went silent for the Zenoh lease) the index is released, and the
//! oldest claim still alive takes it (a restarted agent whose old process was still
//! linked joins then). A link that comes back after a lost link claims again, under
//! the same rule. The key is the agent index; the identity is the ZID today, and a
//! per-agent identity (a user name, a certificate) can replace it without changing
//! the rule.
//!
//! Pure: the bridge (`bridge.rs`) feeds it the claims and departures and carries out
//! what it answers.

use crate::summary::RefusedLink;
use std::collections::BTreeMap;

/// A link claiming an index.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Claim {
    /// Its Zenoh session id.
    pub zid: String,
    /// The address the ground station sees it at.
    pub address: String,
}

/// What the bridge does about a claim or a departure.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Action {
    /// `zid` now holds `agent`: tell it, relay the agent's ready event, and count the
    /// agent as joined (again).
    Grant {
        agent: usize,
        zid: String,
        address: String,
    },
    /// `zid` holds `agent` already and claimed it again: tell it again, nothing else.
    Regrant { agent: usize, zid: String },
    /// `refused.zid` may not have the index: tell it `line`, say `line`, count it.
    Refuse { refused: RefusedLink, line: String },
    /// The holder of `agent` left: the index is free (the agent is lost until a link
    /// takes it again).
    Release { agent: usize, address: String },
}

#[derive(Debug, Clone)]
struct Holder {
    claim: Claim,
    since_tick: u32,
}

#[derive(Debug, Default, Clone)]
struct Slot {
    holder: Option<Holder>,
    /// Refused claims whose links are still alive, oldest first.
    waiting: Vec<Claim>,
}

/// The holder of every remote agent index, and the refused claims waiting for one.
#[derive(Debug, Default, Clone)]
pub struct Bindings {
    slots: BTreeMap<usize, Slot>,
}

/// The one line both ends say about a refused claim.
pub fn refusal_line(agent: usize, holder: &str, since_tick: u32, refused: &str) -> String {
    format!("agent {agent} is already linked from {holder} since tick {since_tick}; refused {refused}")
}

impl Bindings {
    /// The link `claim` claims `agent` at the open tick `tick`.
    pub fn claim(&mut self, agent: usize, claim: Claim, tick: u32) -> Vec<Action> {
        let slot = self.slots.entry(agent).or_default();
        match &slot.holder {
            None => {
                slot.waiting.retain(|c| c.zid != claim.zid);
                let a = Action::Grant {
                    agent,
                    zid: claim.zid.clone(),
                    address: claim.address.clone(),
                };
                slot.holder = Some(Holder {
                    claim,
                    since_tick: tick,
                });
                vec![a]
            }
            Some(h) if h.claim.zid == claim.zid => vec![Action::Regrant {
                agent,
                zid: claim.zid,
            }],
            Some(h) => {
                let line = refusal_line(agent, &h.claim.address, h.since_tick, &claim.address);
                let refused = RefusedLink {
                    agent,
                    address: claim.address.clone(),
                    zid: claim.zid.clone(),
                    tick,
                    held_by: h.claim.address.clone(),
                    held_since_tick: h.since_tick,
                };
                if !slot.waiting.iter().any(|c| c.zid == claim.zid) {
                    slot.waiting.push(claim);
                }
                vec![Action::Refuse { refused, line }]
            }
        }
    }

    /// The link `zid` withdrew its claim on `agent` (its token went: the process ended
    /// or the link was lost) at the open tick `tick`. A holder's departure frees the
    /// index, and the oldest waiting claim takes it.
    pub fn leave(&mut self, agent: usize, zid: &str, tick: u32) -> Vec<Action> {
        let Some(slot) = self.slots.get_mut(&agent) else {
            return Vec::new();
        };
        if slot.holder.as_ref().is_none_or(|h| h.claim.zid != zid) {
            slot.waiting.retain(|c| c.zid != zid);
            return Vec::new();
        }
        let gone = slot.holder.take().map(|h| h.claim.address).unwrap_or_default();
        let mut out = vec![Action::Release { agent, address: gone }];
        if !slot.waiting.is_empty() {
            let next = slot.waiting.remove(0);
            out.extend(self.claim(agent, next, tick));
        }
        out
    }

    /// The link holding `agent`, if any.
    pub fn holder(&self, agent: usize) -> Option<&Claim> {
        self.slots.get(&agent)?.holder.as_ref().map(|h| &h.claim)
    }

    /// Whether any index is held.
    pub fn any_held(&self) -> bool {
        self.slots.values().any(|s| s.holder.is_some())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn c(zid: &str, port: u16) -> Claim {
        Claim {
            zid: zid.into(),
            address: format!("tcp/127.0.0.1:{port}"),
        }
    }

    #[test]
    fn the_first_link_holds_an_index_and_a_second_is_refused_with_one_line() {
        let mut b = Bindings::default();
        assert_eq!(
            b.claim(2, c("a1", 5001), 0),
            vec![Action::Grant {
                agent: 2,
                zid: "a1".into(),
                address: "tcp/127.0.0.1:5001".into()
            }]
        );
        let refused = b.claim(2, c("b2", 5002), 7);
        let line =
            "agent 2 is already linked from tcp/127.0.0.1:5001 since tick 0; refused tcp/127.0.0.1:5002";
        assert_eq!(
            refused,
            vec![Action::Refuse {
                refused: RefusedLink {
                    agent: 2,
                    address: "tcp/127.0.0.1:5002".into(),
                    zid: "b2".into(),
                    tick: 7,
                    held_by: "tcp/127.0.0.1:5001".into(),
                    held_since_tick: 0,
                },
                line: line.into(),
            }]
        );
        // Another index is another slot; the holder claiming again is told again.
        assert!(matches!(
            b.claim(1, c("b2", 5002), 7)[..],
            [Action::Grant { agent: 1, .. }]
        ));
        assert_eq!(
            b.claim(2, c("a1", 5001), 8),
            vec![Action::Regrant {
                agent: 2,
                zid: "a1".into()
            }]
        );
        assert_eq!(b.holder(2).unwrap().zid, "a1");
    }

    #[test]
    fn a_departed_holder_frees_the_index_for_the_oldest_live_claim() {
        let mut b = Bindings::default();
        b.claim(2, c("a1", 5001), 0);
        b.claim(2, c("b2", 5002), 3);
        b.claim(2, c("c3", 5003), 4);
        // A waiting claim that leaves is forgotten; a leave of a link that never
        // claimed changes nothing.
        assert_eq!(b.leave(2, "b2", 5), vec![]);
        assert_eq!(b.leave(3, "zz", 5), vec![]);
        assert_eq!(b.holder(2).unwrap().zid, "a1");
        let after = b.leave(2, "a1", 9);
        assert_eq!(
            after,
            vec![
                Action::Release {
                    agent: 2,
                    address: "tcp/127.0.0.1:5001".into()
                },
                Action::Grant {
                    agent: 2,
                    zid: "c3".into(),
                    address: "tcp/127.0.0.1:5003".into()
                },
            ]
        );
        // The new holder's tick is the tick it took the index at.
        let Action::Refuse { line, .. } = &b.claim(2, c("a1", 5011), 12)[0] else {
            panic!("not refused")
        };
        assert_eq!(
            line,
            "agent 2 is already linked from tcp/127.0.0.1:5003 since tick 9; refused tcp/127.0.0.1:5011"
        );
        // The last holder leaves with the old one waiting: it takes the index back.
        assert!(matches!(
            b.leave(2, "c3", 14)[..],
            [Action::Release { .. }, Action::Grant { ref zid, .. }] if zid == "a1"
        ));
        assert!(b.leave(2, "a1", 15).len() == 1 && !b.any_held());
        // A lost link that comes back claims a free index like any link.
        assert!(matches!(
            b.claim(2, c("a1", 5021), 20)[..],
            [Action::Grant { .. }]
        ));
        assert!(b.any_held());
    }

    #[test]
    fn a_refused_link_claiming_again_waits_once() {
        let mut b = Bindings::default();
        b.claim(0, c("a1", 1), 0);
        b.claim(0, c("b2", 2), 1);
        b.claim(0, c("b2", 2), 2);
        let after = b.leave(0, "a1", 3);
        assert_eq!(after.len(), 2, "{after:?}");
        // b2 holds it, and nobody is left waiting.
        assert_eq!(b.leave(0, "b2", 4).len(), 1);
        assert!(!b.any_held());
    }
}

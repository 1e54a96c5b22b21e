//! The process roles of a swarm. A role is named as a string only where it meets the
//! outside: its subcommand on a child's command line, its log file and its node name.

use swarmloc_common::wire;

/// One process of a swarm, as the launcher starts and supervises it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Role {
    Estimator,
    Planner,
    /// The agent with this index.
    Agent(usize),
}

impl Role {
    /// The estimator and the planner: the roles restarted after a crash.
    pub const CORE: [Role; 2] = [Role::Estimator, Role::Planner];

    /// The id of the ready event this role sends when its ports exist.
    pub fn ready_id(self) -> usize {
        match self {
            Role::Estimator => wire::ready_id::ESTIMATOR,
            Role::Planner => wire::ready_id::PLANNER,
            Role::Agent(i) => wire::ready_id::AGENT_BASE + i,
        }
    }

    /// The agent index of an agent role.
    pub fn agent(self) -> Option<usize> {
        match self {
            Role::Agent(i) => Some(i),
            _ => None,
        }
    }

    /// The subcommand (and its own arguments) that runs this role.
    pub fn subcommand(self) -> Vec<String> {
        match self {
            Role::Estimator => vec!["estimator".into()],
            Role::Planner => vec!["planner".into()],
            Role::Agent(i) => vec!["agent".into(), "--id".into(), i.to_string()],
        }
    }

    /// Its log file under the run directory's `logs/`.
    pub fn log_file(self) -> String {
        format!("{self}.log")
    }
}

/// `estimator`, `planner`, `agent-<i>`: the node name, the log file's stem, and how
/// messages and `summary.json` name the role.
impl std::fmt::Display for Role {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Role::Estimator => f.write_str("estimator"),
            Role::Planner => f.write_str("planner"),
            Role::Agent(i) => write!(f, "agent-{i}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn roles_name_their_ready_event_subcommand_and_log() {
        assert_eq!(Role::Estimator.ready_id(), wire::ready_id::ESTIMATOR);
        assert_eq!(Role::Planner.ready_id(), wire::ready_id::PLANNER);
        assert_eq!(Role::Agent(3).ready_id(), wire::ready_id::AGENT_BASE + 3);
        assert_eq!(Role::Agent(3).subcommand(), ["agent", "--id", "3"]);
        assert_eq!(Role::Planner.subcommand(), ["planner"]);
        assert_eq!(Role::Agent(12).log_file(), "agent-12.log");
        assert_eq!(Role::Estimator.to_string(), "estimator");
        assert_eq!(Role::Agent(0).agent(), Some(0));
        assert_eq!(Role::Planner.agent(), None);
    }
}

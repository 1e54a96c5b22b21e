//! Whether a scenario fits the machine, checked before any work: a belief of millions
//! of particles (and the shared-memory samples a swarm allocates for it) would
//! otherwise abort in an allocation, or make the machine swap.

use crate::args::InputError;
use anyhow::Result;
use swarmloc_common::Scenario;

/// Belief-sized samples the belief service preallocates in `/dev/shm`, the most that
/// can be in use at once: the one the planner plans on (borrowed), the newest sent (in
/// the planner's buffer and held by the estimator as belief t − 1), the estimator's
/// loan of belief t and its loan of the resampled belief, plus one spare (a planner
/// that died holding one, until its node is cleaned up). See docs/runtime.md, "The
/// belief in shared memory"; `runtime::ipc` sizes the service with it.
pub const SHM_BELIEFS: u64 = 5;

/// What one filter and one planner of `scenario` hold, in bytes: the belief and the
/// filter's resampling buffer, the planner's per-(agent, action) predictions.
pub fn trial_bytes(scenario: &Scenario) -> u64 {
    let (n_p, n_v, n_a) = (
        scenario.filter().particles as u64,
        scenario.n_agents() as u64,
        scenario.planner().actions as u64,
    );
    let belief = belief_bytes(scenario);
    let filter = 2 * belief + 16 * n_p;
    let planner = 2 * n_v * n_a * n_p * 8;
    filter + planner
}

/// One belief: `n_p · (3 + 9 n_v)` f64 values.
pub fn belief_bytes(scenario: &Scenario) -> u64 {
    scenario.filter().particles as u64 * (3 + 9 * scenario.n_agents() as u64) * 8
}

/// The machine's memory available to a new process (MemAvailable), in bytes.
fn memory_available() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let kb: u64 = text
        .lines()
        .find_map(|l| l.strip_prefix("MemAvailable:"))?
        .trim()
        .trim_end_matches("kB")
        .trim()
        .parse()
        .ok()?;
    Some(kb * 1024)
}

/// The free bytes of the `/dev/shm` file system.
fn shm_available() -> Option<u64> {
    let st = rustix::fs::statvfs("/dev/shm").ok()?;
    Some(st.f_bavail * st.f_frsize)
}

fn gb(b: u64) -> String {
    format!("{:.2} GB", b as f64 / 1e9)
}

/// Refuses (exit 2) `copies` trials of `scenario` at once, plus `shm` bytes of shared
/// memory, if they do not fit what the machine has available. Where the machine does
/// not say (no /proc), nothing is checked.
pub fn check_fits(scenario: &Scenario, copies: u64, shm: u64, what: &str) -> Result<()> {
    let heap = trial_bytes(scenario).saturating_mul(copies);
    if let Some(avail) = memory_available()
        && heap > avail
    {
        return Err(InputError(format!(
            "{what} needs {heap} bytes ({}) of memory for {} particles and {} agents, \
             {avail} bytes ({}) are available",
            gb(heap),
            scenario.filter().particles,
            scenario.n_agents(),
            gb(avail)
        ))
        .into());
    }
    if shm > 0
        && let Some(avail) = shm_available()
        && shm > avail
    {
        return Err(InputError(format!(
            "{what} needs {shm} bytes ({}) of /dev/shm for the belief of {} particles and {} \
             agents, {avail} bytes ({}) are free",
            gb(shm),
            scenario.filter().particles,
            scenario.n_agents(),
            gb(avail)
        ))
        .into());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_scenario_fits_and_two_million_particles_for_64_agents_do_not() {
        let s = Scenario::default_paper();
        // 2000 · 39 · 8 bytes per belief.
        assert_eq!(belief_bytes(&s), 624_000);
        assert!(check_fits(&s, 2, SHM_BELIEFS * belief_bytes(&s), "run").is_ok());
        let s = s.modified(|f| f.filter.particles = 2_000_000).unwrap();
        let s = s.modified(|f| f.agents.count = 64).unwrap();
        assert_eq!(belief_bytes(&s), 2_000_000 * 579 * 8);
        if memory_available().is_some() {
            let e = check_fits(&s, 1, 0, "run").unwrap_err().to_string();
            assert!(
                e.contains("bytes") && e.contains("available") && !e.contains('\n'),
                "{e}"
            );
        }
    }
}

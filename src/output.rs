//! What runs write: `trace.csv`, `summary.json`, run directories.

use crate::trial::{MethodRun, TickRecord};
use anyhow::{Context, Result};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// The header of `trace.csv` for `n_agents` agents.
pub fn trace_header(n_agents: usize) -> String {
    let mut h = String::from("tick,method,target_err_m,agent_err_m,target_x,target_y,n_eff,resampled");
    for i in 0..n_agents {
        write!(h, ",u_{i},est_x_{i},est_y_{i},true_x_{i},true_y_{i}").unwrap();
    }
    h
}

/// One `trace.csv` row. Floats use Rust's shortest round-trip form, so the text is
/// lossless and identical wherever the numbers are.
pub fn trace_row(r: &TickRecord) -> String {
    let mut s = format!(
        "{},{},{},{},{},{},{},{}",
        r.tick,
        r.method,
        r.target_err_m,
        r.agent_err_m,
        r.target_est.x,
        r.target_est.y,
        r.n_eff,
        u8::from(r.resampled)
    );
    for i in 0..r.agent_est.len() {
        let (e, t) = (r.agent_est[i], r.agent_true[i]);
        write!(s, ",{},{},{},{},{}", r.controls[i], e.x, e.y, t.x, t.y).unwrap();
    }
    s
}

/// The whole trace: per tick, one row per method in the order given.
pub fn trace_csv(runs: &[MethodRun]) -> String {
    let n_agents = runs.first().map_or(0, |r| r.records[0].agent_est.len());
    let mut out = trace_header(n_agents);
    out.push('\n');
    let ticks = runs.first().map_or(0, |r| r.records.len());
    for t in 0..ticks {
        for run in runs {
            out.push_str(&trace_row(&run.records[t]));
            out.push('\n');
        }
    }
    out
}

/// `runs/<UTC timestamp>` (with a suffix if taken) under `base`.
pub fn fresh_run_dir(base: &Path, prefix: &str) -> PathBuf {
    let stamp = utc_stamp(std::time::SystemTime::now());
    let mut dir = base.join(format!("{prefix}{stamp}"));
    let mut n = 2;
    while dir.exists() {
        dir = base.join(format!("{prefix}{stamp}-{n}"));
        n += 1;
    }
    dir
}

/// `YYYYMMDD-HHMMSS` in UTC.
pub fn utc_stamp(t: std::time::SystemTime) -> String {
    let secs = t.duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
    let (days, rem) = (secs / 86_400, secs % 86_400);
    // Civil date from days since 1970-01-01 (Howard Hinnant's algorithm).
    let z = days as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}{m:02}{d:02}-{:02}{:02}{:02}",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

/// Creates `dir` and writes `name` in it.
pub fn write_file(dir: &Path, name: &str, contents: &str) -> Result<PathBuf> {
    std::fs::create_dir_all(dir)
        .with_context(|| format!("failed to create the output directory {}", dir.display()))?;
    let path = dir.join(name);
    std::fs::write(&path, contents).with_context(|| format!("failed to write {}", path.display()))?;
    Ok(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn utc_stamp_formats_known_instants() {
        let t = std::time::UNIX_EPOCH + std::time::Duration::from_secs(1_797_204_000);
        assert_eq!(utc_stamp(t), "20261213-232000");
        assert_eq!(utc_stamp(std::time::UNIX_EPOCH), "19700101-000000");
    }
}

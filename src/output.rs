//! Files: run directories, writing a result, reading a CSV file back.

use anyhow::{Context, Result, bail};
use std::path::{Path, PathBuf};
use swarmloc_common::Method;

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

/// A CSV file read back: its header and rows, with column lookup by name.
pub struct Csv {
    pub path: String,
    header: Vec<String>,
    pub rows: Vec<Vec<String>>,
}

impl Csv {
    pub fn read(path: &Path) -> Result<Self> {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
        let mut lines = text.lines();
        let header: Vec<String> = lines
            .next()
            .unwrap_or("")
            .split(',')
            .map(str::to_string)
            .collect();
        let rows: Vec<Vec<String>> = lines
            .map(|l| l.split(',').map(str::to_string).collect())
            .collect();
        let p = path.display().to_string();
        if let Some((i, _)) = rows.iter().enumerate().find(|(_, r)| r.len() != header.len()) {
            bail!(
                "{p}: line {} has a different number of fields than the header",
                i + 2
            );
        }
        Ok(Self {
            path: p,
            header,
            rows,
        })
    }

    pub fn col(&self, name: &str) -> Result<usize> {
        self.header
            .iter()
            .position(|h| h == name)
            .with_context(|| format!("{}: no column `{name}`", self.path))
    }

    pub fn f64(&self, row: usize, col: usize) -> Result<f64> {
        self.rows[row][col].parse().with_context(|| {
            format!(
                "{}: line {}: `{}` is not a number",
                self.path,
                row + 2,
                self.rows[row][col]
            )
        })
    }

    pub fn method(&self, row: usize, col: usize) -> Result<Method> {
        self.rows[row][col]
            .parse()
            .map_err(|e: String| anyhow::anyhow!("{}: line {}: {e}", self.path, row + 2))
    }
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

//! What several commands take from the command line: the scenario options, the choice
//! of methods, and the error types that turn bad input into exit code 2.

use anyhow::Result;
use clap::Args;
use std::path::PathBuf;
use swarmloc_common::scenario::{ScenarioDraft, ScenarioError};
use swarmloc_common::{Method, Scenario};

/// Bad input from the user: exit code 2, and its message is the one line printed.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct InputError(pub String);

/// A scenario the user gave that cannot be used: bad input, exit code 2, like
/// [`InputError`]. Its message is the whole line printed (the scenario's error
/// included), and the [`ScenarioError`] stays its source.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioInputError {
    /// Occurs when the `--scenario` file cannot be read.
    #[error("cannot read scenario file {}: {source}", path.display())]
    Unreadable {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// Occurs when the scenario does not parse or a field is outside its domain.
    #[error("{0}")]
    Invalid(#[from] ScenarioError),
    /// Occurs when a command-line override (`--agents`, `--ticks`, …) put a field
    /// outside its domain.
    #[error("{0} (after command-line overrides)")]
    InvalidAfterOverrides(#[source] ScenarioError),
}

/// The line a user sees for bad input, if `e` is bad input (exit code 2): the
/// message of the first [`InputError`] or [`ScenarioInputError`] in its chain.
pub fn input_line(e: &anyhow::Error) -> Option<String> {
    e.chain().find_map(|c| {
        if let Some(ie) = c.downcast_ref::<InputError>() {
            Some(ie.to_string())
        } else {
            c.downcast_ref::<ScenarioInputError>().map(ToString::to_string)
        }
    })
}

/// The scenario options of every command: a file (or the embedded default) and the
/// overrides of its fields. `montecarlo` sweeps the noise level itself and takes
/// [`ScenarioBaseArgs`] alone.
#[derive(Debug, Clone, Args)]
pub struct ScenarioArgs {
    #[command(flatten)]
    pub base: ScenarioBaseArgs,
    /// Motion noise level, as a multiple of P0 (overrides the scenario's).
    #[arg(long, value_name = "LEVEL")]
    pub noise: Option<f64>,
}

/// The scenario options but the noise level.
#[derive(Debug, Clone, Default, Args)]
pub struct ScenarioBaseArgs {
    /// Scenario TOML file (default: the embedded paper setup).
    #[arg(long, value_name = "FILE")]
    pub scenario: Option<PathBuf>,
    /// Master seed (overrides the scenario's).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Number of particles (overrides the scenario's).
    #[arg(long, value_name = "N")]
    pub particles: Option<usize>,
    /// Number of agents (overrides the scenario's).
    #[arg(long, value_name = "N")]
    pub agents: Option<usize>,
    /// Number of ticks (overrides the scenario's).
    #[arg(long, value_name = "N")]
    pub ticks: Option<u32>,
}

impl ScenarioBaseArgs {
    /// The scenario file (or the embedded default) with these overrides and the noise
    /// level `noise` applied, validated.
    pub fn load_with_noise(&self, noise: Option<f64>) -> Result<Scenario> {
        let mut draft = match &self.scenario {
            None => ScenarioDraft::default_paper(),
            Some(path) => {
                let text =
                    std::fs::read_to_string(path).map_err(|source| ScenarioInputError::Unreadable {
                        path: path.clone(),
                        source,
                    })?;
                Scenario::parse_toml(&text, &path.display().to_string())
                    .map_err(ScenarioInputError::Invalid)?
            }
        };
        let s = draft.fields();
        if let Some(v) = self.seed {
            s.seed = v;
        }
        if let Some(v) = noise {
            s.noise.level = v;
        }
        if let Some(v) = self.particles {
            s.filter.particles = v;
        }
        if let Some(v) = self.agents {
            s.agents.count = v;
        }
        if let Some(v) = self.ticks {
            s.ticks = v;
        }
        let overridden = noise.is_some()
            || self.seed.is_some()
            || self.particles.is_some()
            || self.agents.is_some()
            || self.ticks.is_some();
        let scenario = draft.validate().map_err(|e| -> anyhow::Error {
            if overridden {
                ScenarioInputError::InvalidAfterOverrides(e).into()
            } else {
                ScenarioInputError::Invalid(e).into()
            }
        })?;
        Ok(scenario)
    }

    /// How a command line names this scenario, for reproduction hints.
    pub fn origin(&self) -> String {
        self.scenario
            .as_ref()
            .map_or_else(|| "<embedded default>".to_string(), |p| p.display().to_string())
    }
}

impl ScenarioArgs {
    /// The scenario file (or the embedded default) with the overrides applied, validated.
    pub fn load(&self) -> Result<Scenario> {
        self.base.load_with_noise(self.noise)
    }

    /// How a command line names this scenario, for reproduction hints.
    pub fn origin(&self) -> String {
        self.base.origin()
    }

    /// These options as command-line arguments, for the processes `launch` starts.
    pub fn to_args(&self) -> Vec<String> {
        let b = &self.base;
        let mut a = Vec::new();
        if let Some(p) = &b.scenario {
            a.push("--scenario".to_string());
            a.push(p.display().to_string());
        }
        let mut opt = |name: &str, v: Option<String>| {
            if let Some(v) = v {
                a.push(name.to_string());
                a.push(v);
            }
        };
        opt("--seed", b.seed.map(|v| v.to_string()));
        opt("--noise", self.noise.map(|v| v.to_string()));
        opt("--particles", b.particles.map(|v| v.to_string()));
        opt("--agents", b.agents.map(|v| v.to_string()));
        opt("--ticks", b.ticks.map(|v| v.to_string()));
        a
    }
}

/// The motion-noise levels a study sweeps (`montecarlo`, `bench planner`).
#[derive(Debug, Clone, Args)]
pub struct NoiseLevels {
    /// Motion noise levels, as multiples of P0.
    #[arg(
        long,
        value_name = "LIST",
        value_delimiter = ',',
        default_value = "0,0.5,1,2,4,6"
    )]
    pub noise: Vec<f64>,
}

impl NoiseLevels {
    /// At least one level, each finite and ≥ 0.
    pub fn validate(&self) -> Result<(), InputError> {
        if self.noise.is_empty() {
            return Err(InputError("`--noise` must list at least one level".into()));
        }
        match self.noise.iter().find(|l| !(l.is_finite() && **l >= 0.0)) {
            Some(l) => Err(InputError(format!(
                "`--noise` levels must be finite and >= 0, got {l}"
            ))),
            None => Ok(()),
        }
    }
}

/// `--method` of `run`: one method, or `both` side by side on identical noise.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MethodSelection(pub Vec<Method>);

impl std::str::FromStr for MethodSelection {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if s == "both" {
            Ok(Self(Method::PAPER.to_vec()))
        } else {
            s.parse::<Method>()
                .map(|m| Self(vec![m]))
                .map_err(|_| format!("expected proposed, pf-only, lookahead or both, got {s:?}"))
        }
    }
}

impl std::fmt::Display for MethodSelection {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.0 == Method::PAPER {
            f.write_str("both")
        } else {
            let names: Vec<&str> = self.0.iter().map(|m| m.name()).collect();
            f.write_str(&names.join(","))
        }
    }
}

/// The runtime (`launch` and its roles, `bench latency`) carries the paper's one
/// emitter on the wire so far (issue 37): a scenario with several, moving, scheduled or
/// non-uniform emitters is refused there in one line; `run` and `montecarlo` take it.
pub fn runtime_carries(scenario: &Scenario) -> Result<()> {
    let e = &scenario.emitters()[0];
    if scenario.n_emitters() > 1
        || !e.is_static()
        || !e.always_heard()
        || !matches!(e.prior(), swarmloc_common::scenario::EmitterPrior::Uniform(r) if r == scenario.region())
    {
        return Err(InputError(
            "scenario: the runtime carries one static emitter heard every tick with the region as its prior; several, moving, scheduled or non-uniform emitters run with `swarmloc run` and `swarmloc montecarlo` only".into(),
        )
        .into());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use swarmloc_common::scenario::DEFAULT_SCENARIO_TOML;

    fn with_file(path: &std::path::Path) -> ScenarioBaseArgs {
        ScenarioBaseArgs {
            scenario: Some(path.to_path_buf()),
            ..Default::default()
        }
    }

    #[test]
    fn a_scenario_that_cannot_be_used_is_bad_input_with_its_error_kept_as_the_source() {
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("missing.toml");
        let e = with_file(&missing).load_with_noise(None).unwrap_err();
        assert!(
            matches!(e.downcast_ref(), Some(ScenarioInputError::Unreadable { path, .. }) if *path == missing),
            "{e:#}"
        );
        assert_eq!(
            input_line(&e),
            Some(format!(
                "cannot read scenario file {}: No such file or directory (os error 2)",
                missing.display()
            ))
        );

        let bad = dir.path().join("bad.toml");
        std::fs::write(&bad, DEFAULT_SCENARIO_TOML.replace("count = 4", "count = 0")).unwrap();
        let e = with_file(&bad).load_with_noise(None).unwrap_err();
        assert!(
            matches!(
                e.downcast_ref(),
                Some(ScenarioInputError::Invalid(ScenarioError::Count {
                    field: "agents.count",
                    got: 0,
                    ..
                }))
            ),
            "{e:#}"
        );
        assert_eq!(
            input_line(&e).as_deref(),
            Some("scenario: `agents.count` must be in 1..=64, got 0")
        );

        let unparsable = dir.path().join("unparsable.toml");
        std::fs::write(&unparsable, "ticks = \"many\"").unwrap();
        let e = with_file(&unparsable).load_with_noise(None).unwrap_err();
        assert!(
            matches!(
                e.downcast_ref(),
                Some(ScenarioInputError::Invalid(ScenarioError::Parse { .. }))
            ),
            "{e:#}"
        );

        let overridden = ScenarioBaseArgs {
            ticks: Some(0),
            ..Default::default()
        };
        let e = overridden.load_with_noise(None).unwrap_err();
        assert!(
            matches!(
                e.downcast_ref(),
                Some(ScenarioInputError::InvalidAfterOverrides(
                    ScenarioError::Invalid { field: "ticks", .. }
                ))
            ),
            "{e:#}"
        );
        assert_eq!(
            input_line(&e).as_deref(),
            Some("scenario: `ticks` must be > 0, got 0 (after command-line overrides)")
        );
    }

    #[test]
    fn an_error_without_bad_input_in_its_chain_has_no_input_line() {
        let e = anyhow::anyhow!("the swarm failed").context("while launching");
        assert_eq!(input_line(&e), None);
        let e = anyhow::Error::new(InputError("`--x` must be > 0, got 0".into())).context("reading options");
        assert_eq!(input_line(&e).as_deref(), Some("`--x` must be > 0, got 0"));
    }
}

//! `swarmloc agent --id I --shim stdio`: agent I spoken for by a driver behind a pipe
//! (a vehicle, a hardware-in-the-loop rig, a replay), one JSON object per line. On the
//! wire the process is indistinguishable from a simulated agent.
//!
//! Per tick t ≥ 1 this process writes the control on stdout,
//! `{"tick":t,"bank_rad":u}`, and reads the driver's answer from stdin,
//! `{"tick":t,"bank_rad":applied,"snr":z}` with optionally `"true_pose":[x,y,psi]`,
//! then publishes the sample (and the true pose) and notifies. At the start it writes
//! `{"tick":0}`, and the driver answers `{"tick":0}` or `{"tick":0,"true_pose":[…]}`
//! (the pose before any command). A true pose the driver does not give is published
//! as unknown (all NaN): the recorder writes NaN for that agent's true position and
//! errors. A malformed answer, or one for another tick, gets a one-line error on
//! stderr and is not sent; the process keeps reading for a valid one. A closed stdin
//! ends the process with an error.
//!
//! A shim started into a swarm that is already running (a restarted driver) joins at
//! the first control it sees: it asks its driver for that tick only. The estimator
//! counts the ticks it missed as missing samples and uses it again from its next
//! sample on.

use crate::runtime::agent::flight::{Step, Vehicle};
use anyhow::{Context, Result, bail};
use serde::Deserialize;
use std::io::{BufRead, Write};

/// The longest answer line read (a valid one is under 200 bytes).
const MAX_LINE: u64 = 4096;

/// The driver's answer for one tick.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Answer {
    pub tick: u32,
    pub bank_rad: Option<f64>,
    pub snr: Option<f64>,
    pub true_pose: Option<[f64; 3]>,
}

/// Parses and checks an answer line for `tick`: at t ≥ 1 `bank_rad` and `snr` are
/// required; every number must be finite.
pub fn parse_answer(line: &str, tick: u32) -> Result<Answer, String> {
    let a: Answer = serde_json::from_str(line.trim()).map_err(|e| e.to_string().replace('\n', " "))?;
    if a.tick != tick {
        return Err(format!("answer for tick {}, expected {tick}", a.tick));
    }
    if tick > 0 {
        for (name, v) in [("bank_rad", a.bank_rad), ("snr", a.snr)] {
            match v {
                None => return Err(format!("`{name}` is missing")),
                Some(v) if !v.is_finite() => return Err(format!("`{name}` is not finite")),
                Some(_) => {}
            }
        }
    }
    if a.true_pose.is_some_and(|p| !p.iter().all(|v| v.is_finite())) {
        return Err("`true_pose` is not finite".into());
    }
    Ok(a)
}

/// The driver end of the pipe.
pub struct Driver<R, W> {
    input: R,
    output: W,
    name: String,
}

impl<R: BufRead, W: Write> Driver<R, W> {
    /// Sends the request of `tick` and reads lines until a valid answer comes.
    fn ask(&mut self, tick: u32, bank_rad: Option<f64>) -> Result<Answer> {
        match bank_rad {
            Some(u) => writeln!(self.output, "{{\"tick\":{tick},\"bank_rad\":{u}}}"),
            None => writeln!(self.output, "{{\"tick\":{tick}}}"),
        }
        .and_then(|()| self.output.flush())
        .context("failed to write to the driver (stdout)")?;
        loop {
            let mut buf = Vec::new();
            let n = <&mut R as std::io::Read>::take(&mut self.input, MAX_LINE)
                .read_until(b'\n', &mut buf)
                .context("failed to read from the driver (stdin)")?;
            if n == 0 {
                bail!("the driver closed stdin while tick {tick} was awaited");
            }
            if buf.last() != Some(&b'\n') && n as u64 == MAX_LINE {
                tracing::warn!(
                    "{}: rejected a driver line: longer than {MAX_LINE} bytes",
                    self.name
                );
                // Skip the rest of the long line.
                let mut rest = Vec::new();
                self.input.read_until(b'\n', &mut rest)?;
                continue;
            }
            let line = String::from_utf8_lossy(&buf);
            if line.trim().is_empty() {
                continue;
            }
            match parse_answer(&line, tick) {
                Ok(a) => return Ok(a),
                Err(e) => tracing::warn!("{}: rejected a driver line: {e}", self.name),
            }
        }
    }
}

impl<R: BufRead, W: Write> Vehicle for Driver<R, W> {
    fn start(&mut self) -> Result<Option<[f64; 3]>> {
        Ok(self.ask(0, None)?.true_pose)
    }

    /// A driver that answers without `bank_rad` or `snr` cannot get past `ask` at
    /// t ≥ 1 (`parse_answer` requires both).
    fn step(&mut self, tick: u32, bank: f64) -> Result<Step> {
        let a = self.ask(tick, Some(bank))?;
        Ok(Step {
            applied_bank_rad: a.bank_rad.unwrap_or(bank),
            snr: a.snr.unwrap_or(f64::NAN),
            true_pose: a.true_pose,
        })
    }

    fn joins_running_swarms(&self) -> bool {
        true
    }
}

/// The driver of agent `name` on this process's stdin and stdout.
pub fn vehicle(name: &str) -> Driver<std::io::StdinLock<'static>, std::io::StdoutLock<'static>> {
    Driver {
        input: std::io::stdin().lock(),
        output: std::io::stdout().lock(),
        name: name.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn answers_are_checked_before_anything_is_sent() {
        let a = parse_answer(r#"{"tick":3,"bank_rad":0.1,"snr":2.5}"#, 3).unwrap();
        assert_eq!((a.bank_rad, a.snr, a.true_pose), (Some(0.1), Some(2.5), None));
        let p = parse_answer(r#"{"tick":0,"true_pose":[1,2,0.5]}"#, 0).unwrap();
        assert_eq!(p.true_pose, Some([1.0, 2.0, 0.5]));
        for (line, want) in [
            (r#"{"tick":4,"bank_rad":0.1,"snr":2.5}"#, "expected 3"),
            (r#"{"tick":3,"snr":2.5}"#, "`bank_rad` is missing"),
            (r#"{"tick":3,"bank_rad":0.1,"snr":2.5,"x":1}"#, "unknown field"),
            (r#"{"tick":3,"bank_rad":0.1,"snr":1e999}"#, ""),
            ("not json", ""),
            (r#"{"tick":3,"bank_rad":0.1,"snr":2.5,"true_pose":[1,2]}"#, ""),
        ] {
            let e = parse_answer(line, 3).unwrap_err();
            assert!(e.contains(want) && !e.contains('\n'), "{line}: {e}");
        }
    }

    proptest::proptest! {
        /// The stdio protocol's parser on arbitrary text: an answer or a one-line
        /// error, never a panic; an accepted answer is finite and for the tick asked.
        #[test]
        fn any_answer_line_is_parsed_or_rejected_in_one_line(line in ".{0,200}", tick in 0u32..5) {
            match parse_answer(&line, tick) {
                Ok(a) => {
                    proptest::prop_assert_eq!(a.tick, tick);
                    proptest::prop_assert!(a.bank_rad.is_none_or(f64::is_finite));
                    proptest::prop_assert!(a.snr.is_none_or(f64::is_finite));
                }
                Err(e) => proptest::prop_assert!(!e.contains('\n')),
            }
        }

        /// The driver end on arbitrary bytes (not UTF-8, overlong lines, no newline):
        /// it returns an answer or an error, and never panics.
        #[test]
        fn the_driver_survives_arbitrary_bytes(bytes in proptest::collection::vec(proptest::prelude::any::<u8>(), 0..6000)) {
            let mut d = Driver {
                input: &bytes[..],
                output: Vec::new(),
                name: "agent-0".into(),
            };
            let _ = d.ask(1, Some(0.0));
        }

        /// Near-valid JSON: every field replaced by arbitrary numbers or junk.
        #[test]
        fn near_valid_answers_never_panic(u in proptest::prelude::any::<f64>(), z in proptest::prelude::any::<f64>(), junk in "[a-z0-9\\[\\]{}\",:.eE+-]{0,12}") {
            for line in [
                format!("{{\"tick\":1,\"bank_rad\":{u},\"snr\":{z}}}"),
                format!("{{\"tick\":1,\"bank_rad\":{junk},\"snr\":{z}}}"),
                format!("{{\"tick\":1,\"bank_rad\":{u},\"snr\":1,\"true_pose\":[{junk}]}}"),
            ] {
                if let Ok(a) = parse_answer(&line, 1) {
                    proptest::prop_assert!(a.bank_rad.unwrap().is_finite() && a.snr.unwrap().is_finite());
                }
            }
        }
    }

    #[test]
    fn the_driver_skips_bad_lines_and_fails_on_a_closed_pipe() {
        let input = b"garbage\n\n{\"tick\":1,\"bank_rad\":0.2,\"snr\":3}\n" as &[u8];
        let mut d = Driver {
            input,
            output: Vec::new(),
            name: "agent-0".into(),
        };
        let a = d.ask(1, Some(0.25)).unwrap();
        assert_eq!(a.bank_rad, Some(0.2));
        assert_eq!(
            String::from_utf8(d.output.clone()).unwrap(),
            "{\"tick\":1,\"bank_rad\":0.25}\n"
        );
        assert!(
            d.ask(2, Some(0.0))
                .unwrap_err()
                .to_string()
                .contains("closed stdin")
        );
    }
}

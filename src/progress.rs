//! Progress of a long command on stderr, as `run`, `montecarlo` and `launch` show it: a
//! bar on a terminal, otherwise one line every [`LINE_EVERY`]; both with the rate and
//! the time left, so a mission that will take days says so.

use std::io::IsTerminal;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

/// How often a line is printed when stderr is not a terminal.
pub const LINE_EVERY: Duration = Duration::from_secs(10);

/// What is counted, for the bar and the lines.
#[derive(Debug, Clone, Copy)]
pub struct Counted {
    /// The command, as each line starts (`montecarlo`).
    pub command: &'static str,
    /// The unit, plural (`runs`).
    pub unit: &'static str,
}

/// What a study has done so far: finished units (runs) and, across every run, the
/// ticks finished (those of runs still going included), which the rate and the time
/// left are reckoned in: a study of one long run finishes no run for days.
#[derive(Debug, Default)]
pub struct Done {
    pub units: AtomicUsize,
    pub ticks: AtomicU64,
}

/// The counts a display reads.
enum Source {
    /// One count of `what.unit`, out of a total.
    Units(Arc<AtomicUsize>, usize),
    /// Units and ticks ([`Done`]), out of their totals.
    Ticks(Arc<Done>, usize, u64),
}

impl Source {
    /// (units done, what the rate counts: done and total).
    fn read(&self) -> (usize, u64, u64) {
        match self {
            Source::Units(n, total) => {
                let n = n.load(Ordering::Relaxed);
                (n, n as u64, *total as u64)
            }
            Source::Ticks(d, _, total) => (
                d.units.load(Ordering::Relaxed),
                d.ticks.load(Ordering::Relaxed),
                *total,
            ),
        }
    }
}

/// A running progress display; [`Progress::finish`] ends it.
pub struct Progress {
    finished: Arc<AtomicBool>,
    thread: std::thread::JoinHandle<()>,
}

/// `secs` as a person reads a time left: `7 s`, `12 min 05 s`, `3 h 20 min`,
/// `22 d 04 h`; `?` while there is no rate yet.
pub fn time_left(secs: f64) -> String {
    if !secs.is_finite() || secs < 0.0 {
        return "?".into();
    }
    let s = secs.round() as u64;
    match s {
        0..60 => format!("{s} s"),
        60..3600 => format!("{} min {:02} s", s / 60, s % 60),
        3600..86_400 => format!("{} h {:02} min", s / 3600, s % 3600 / 60),
        _ => format!("{} d {:02} h", s / 86_400, s % 86_400 / 3600),
    }
}

/// The line printed every [`LINE_EVERY`] when stderr is not a terminal.
fn line(what: Counted, source: &Source, elapsed_s: f64) -> String {
    let (units, n, total) = source.read();
    let rate = n as f64 / elapsed_s;
    let eta = if rate > 0.0 {
        total.saturating_sub(n) as f64 / rate
    } else {
        f64::NAN
    };
    let (command, unit) = (what.command, what.unit);
    match source {
        Source::Units(..) => format!(
            "{command}: {n}/{total} {unit}, {rate:.1} {unit}/s, ETA {}",
            time_left(eta)
        ),
        Source::Ticks(_, total_units, _) => format!(
            "{command}: {units}/{total_units} {unit}, {n}/{total} ticks, {rate:.1} ticks/s, ETA {}",
            time_left(eta)
        ),
    }
}

impl Progress {
    /// Shows `done` out of `total` until finished. The display starts once `done` is
    /// above zero, so what a command prints before its work starts is not interleaved
    /// with a bar.
    pub fn start(done: Arc<AtomicUsize>, total: usize, what: Counted) -> Self {
        Self::show(Source::Units(done, total), what)
    }

    /// Shows `done`'s units out of `units` and its ticks out of `ticks`, the rate and
    /// the time left in ticks; starts once a tick is done.
    pub fn start_ticks(done: Arc<Done>, units: usize, ticks: u64, what: Counted) -> Self {
        Self::show(Source::Ticks(done, units, ticks), what)
    }

    fn show(source: Source, what: Counted) -> Self {
        let finished = Arc::new(AtomicBool::new(false));
        let stop = Arc::clone(&finished);
        let start = Instant::now();
        let thread = std::thread::spawn(move || {
            let poll = Duration::from_millis(200);
            while source.read().1 == 0 {
                if stop.load(Ordering::Relaxed) {
                    return;
                }
                std::thread::sleep(poll);
            }
            if std::io::stderr().is_terminal() {
                let (bar, template) = match &source {
                    Source::Units(_, total) => (
                        indicatif::ProgressBar::new(*total as u64),
                        format!(
                            "{{bar:40}} {{pos}}/{{len}} {}  {{per_sec}}  ETA {{eta}}",
                            what.unit
                        ),
                    ),
                    Source::Ticks(_, _, ticks) => (
                        indicatif::ProgressBar::new(*ticks),
                        format!(
                            "{{bar:40}} {{pos}}/{{len}} ticks  {{per_sec}}  ETA {{eta}}  {{msg}} {}",
                            what.unit
                        ),
                    ),
                };
                bar.set_style(
                    indicatif::ProgressStyle::with_template(&template).expect("a valid progress template"),
                );
                let update = |bar: &indicatif::ProgressBar| {
                    let (n, ticks, _) = source.read();
                    bar.set_position(ticks);
                    if let Source::Ticks(_, total, _) = &source {
                        bar.set_message(format!("{n}/{total}"));
                    }
                };
                while !stop.load(Ordering::Relaxed) {
                    update(&bar);
                    std::thread::sleep(poll);
                }
                update(&bar);
                bar.finish();
                // The finished bar stays; what the command prints next starts below it.
                eprintln!();
            } else {
                let mut last = start;
                while !stop.load(Ordering::Relaxed) {
                    std::thread::sleep(poll);
                    if last.elapsed() >= LINE_EVERY {
                        last = Instant::now();
                        eprintln!("{}", line(what, &source, start.elapsed().as_secs_f64()));
                    }
                }
            }
        });
        Self { finished, thread }
    }

    /// Ends the display (the bar shows its last count).
    pub fn finish(self) {
        self.finished.store(true, Ordering::Relaxed);
        self.thread.join().ok();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_time_left_reads_in_the_largest_units_that_fit() {
        assert_eq!(time_left(7.2), "7 s");
        assert_eq!(time_left(59.4), "59 s");
        assert_eq!(time_left(725.0), "12 min 05 s");
        assert_eq!(time_left(3.0 * 3600.0 + 20.0 * 60.0 + 9.0), "3 h 20 min");
        assert_eq!(time_left(22.0 * 86_400.0 + 4.0 * 3600.0 + 100.0), "22 d 04 h");
        assert_eq!(time_left(f64::NAN), "?");
    }

    #[test]
    fn a_study_line_counts_runs_and_reckons_its_rate_and_time_left_in_ticks() {
        let what = Counted {
            command: "montecarlo",
            unit: "runs",
        };
        let done = Arc::new(Done::default());
        done.units.store(1, Ordering::Relaxed);
        done.ticks.store(3_000, Ordering::Relaxed);
        let l = line(what, &Source::Ticks(done, 4, 1_200_000), 10.0);
        // 300 ticks/s, 1 197 000 ticks to go: 3990 s.
        assert_eq!(
            l,
            "montecarlo: 1/4 runs, 3000/1200000 ticks, 300.0 ticks/s, ETA 1 h 06 min"
        );
        let rows = Arc::new(AtomicUsize::new(22_900));
        let what = Counted {
            command: "launch",
            unit: "ticks",
        };
        assert_eq!(
            line(what, &Source::Units(rows, 40_001), 10.0),
            "launch: 22900/40001 ticks, 2290.0 ticks/s, ETA 7 s"
        );
    }
}

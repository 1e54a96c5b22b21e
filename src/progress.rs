//! Progress of a long command on stderr, as `montecarlo` and `launch` show it: a bar
//! on a terminal, otherwise one line every [`LINE_EVERY`].

use std::io::IsTerminal;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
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

/// A running progress display; [`Progress::finish`] ends it.
pub struct Progress {
    finished: Arc<AtomicBool>,
    thread: std::thread::JoinHandle<()>,
}

impl Progress {
    /// Shows `done` out of `total` until finished. The display starts once `done` is
    /// above zero, so what a command prints before its work starts is not interleaved
    /// with a bar.
    pub fn start(done: Arc<AtomicUsize>, total: usize, what: Counted) -> Self {
        let finished = Arc::new(AtomicBool::new(false));
        let stop = Arc::clone(&finished);
        let start = Instant::now();
        let thread = std::thread::spawn(move || {
            let poll = Duration::from_millis(200);
            while done.load(Ordering::Relaxed) == 0 {
                if stop.load(Ordering::Relaxed) {
                    return;
                }
                std::thread::sleep(poll);
            }
            if std::io::stderr().is_terminal() {
                let template = format!(
                    "{{bar:40}} {{pos}}/{{len}} {}  {{per_sec}}  ETA {{eta}}",
                    what.unit
                );
                let bar = indicatif::ProgressBar::new(total as u64);
                bar.set_style(
                    indicatif::ProgressStyle::with_template(&template).expect("a valid progress template"),
                );
                while !stop.load(Ordering::Relaxed) {
                    bar.set_position(done.load(Ordering::Relaxed) as u64);
                    std::thread::sleep(poll);
                }
                bar.set_position(done.load(Ordering::Relaxed) as u64);
                bar.finish();
                // The finished bar stays; what the command prints next starts below it.
                eprintln!();
            } else {
                let mut last = start;
                while !stop.load(Ordering::Relaxed) {
                    std::thread::sleep(poll);
                    if last.elapsed() >= LINE_EVERY {
                        last = Instant::now();
                        let n = done.load(Ordering::Relaxed);
                        let rate = n as f64 / start.elapsed().as_secs_f64();
                        let eta = if rate > 0.0 {
                            total.saturating_sub(n) as f64 / rate
                        } else {
                            f64::NAN
                        };
                        eprintln!(
                            "{}: {n}/{total} {}, {rate:.1} {}/s, ETA {eta:.0} s",
                            what.command, what.unit, what.unit
                        );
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

//! What `bench ipc` measured: per size and transport, the one-way latencies.

use serde::{Deserialize, Serialize};

/// One transport at one size: one-way latencies in microseconds.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Latency {
    pub count: usize,
    pub min_us: f64,
    pub p50_us: f64,
    pub p99_us: f64,
    pub max_us: f64,
}

impl Latency {
    pub fn of(mut v: Vec<f64>) -> Self {
        v.sort_by(f64::total_cmp);
        let rank = |p: f64| v[((p * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1];
        Latency {
            count: v.len(),
            min_us: v[0],
            p50_us: rank(0.5),
            p99_us: rank(0.99),
            max_us: v[v.len() - 1],
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct SizeResult {
    pub bytes: usize,
    pub iceoryx2: Latency,
    pub socket: Latency,
    /// socket p50 / iceoryx2 p50.
    pub ratio_p50: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct IpcReport {
    pub wakeup: String,
    pub iterations: usize,
    pub sizes: Vec<SizeResult>,
}

//! `run.mcap`: a finished run as an indexed MCAP file for Foxglove, one message per
//! channel per trace row (ticks 0..=T), stamped with the tick's simulated time
//! (tick · dt). Messages are JSON in Foxglove's well-known schemas where one fits
//! (`foxglove.PointCloud`, `foxglove.PosesInFrame`, `foxglove.SceneUpdate`), and in
//! small schemas of our own for the plot panel and the raw inputs. Every channel of a
//! method sits under `/<method>/`, in the frame `map` (x east, y north, metres).
//!
//! The schemas written are the parts of Foxglove's JSON schemas that these messages
//! use (the same titles, fields and types); a reader that knows the schema name needs
//! nothing more.
//!
//! No clock is read: the same run directory gives the same bytes.

use anyhow::{Context, Result};
use mcap::records::MessageHeader;
use nalgebra::{Matrix2, Vector2};
use serde_json::{Value, json};
use std::collections::BTreeMap;
use std::io::{BufWriter, Seek, Write};
use std::path::Path;
use swarmloc_common::{BeliefView, Method, Pose};

/// The file name a run directory gets.
pub const FILE_NAME: &str = "run.mcap";
/// The frame every message is in.
pub const FRAME: &str = "map";

/// The channels of one method, in the order they are added, with their schema names.
pub const CHANNELS: [(&str, &str); 7] = [
    ("particles", "foxglove.PointCloud"),
    ("poses/true", "foxglove.PosesInFrame"),
    ("poses/estimated", "foxglove.PosesInFrame"),
    ("scene", "foxglove.SceneUpdate"),
    ("errors", "swarmloc.Errors"),
    ("samples", "swarmloc.Samples"),
    ("controls", "swarmloc.Controls"),
];

/// What one trace row of one method shows.
pub struct Frame<'a> {
    pub tick: u32,
    pub method: Method,
    /// The filter's belief after the tick (after resampling).
    pub belief: BeliefView<'a>,
    pub true_target: Vector2<f64>,
    /// The true poses (NaN where unknown); ψ as [`crate::record::export`] derives it.
    pub true_poses: &'a [Pose],
    pub target_err_m: f64,
    pub agent_err_m: f64,
    pub n_eff: f64,
    pub resampled: bool,
    /// The commanded bank angles (0 at tick 0, NaN when the planner skipped the tick).
    pub controls: &'a [f64],
    /// Per agent: the bank angle the filter predicted with and the SNR (None if absent).
    pub samples: &'a [(f64, Option<f64>)],
}

/// Writes frames into an MCAP file.
pub struct McapWriter<W: Write + Seek> {
    writer: mcap::Writer<W>,
    /// Per method (in the order first written), the channel ids of [`CHANNELS`].
    channels: Vec<(Method, [u16; CHANNELS.len()])>,
    schemas: BTreeMap<&'static str, u16>,
    sequence: u32,
    dt_ns: f64,
}

impl McapWriter<BufWriter<std::fs::File>> {
    /// Creates `path`.
    pub fn create(path: &Path, dt_s: f64) -> Result<Self> {
        let file =
            std::fs::File::create(path).with_context(|| format!("failed to create {}", path.display()))?;
        Self::new(BufWriter::new(file), dt_s)
    }
}

impl<W: Write + Seek> McapWriter<W> {
    /// An indexed, uncompressed MCAP writer on `w`; tick t is stamped t · `dt_s`.
    pub fn new(w: W, dt_s: f64) -> Result<Self> {
        let writer = mcap::WriteOptions::new()
            .compression(None)
            .profile("")
            .create(w)
            .context("failed to start the MCAP file")?;
        Ok(Self {
            writer,
            channels: Vec::new(),
            schemas: BTreeMap::new(),
            sequence: 0,
            dt_ns: dt_s * 1e9,
        })
    }

    fn channels_of(&mut self, method: Method) -> Result<[u16; CHANNELS.len()]> {
        if let Some((_, c)) = self.channels.iter().find(|(m, _)| *m == method) {
            return Ok(*c);
        }
        let mut ids = [0; CHANNELS.len()];
        for (id, (topic, schema)) in ids.iter_mut().zip(CHANNELS) {
            let schema_id = match self.schemas.get(schema) {
                Some(&s) => s,
                None => {
                    let data = serde_json::to_vec(&schema_json(schema)).expect("a schema serializes");
                    let s = self.writer.add_schema(schema, "jsonschema", &data)?;
                    self.schemas.insert(schema, s);
                    s
                }
            };
            *id = self.writer.add_channel(
                schema_id,
                &format!("/{method}/{topic}"),
                "json",
                &BTreeMap::new(),
            )?;
        }
        self.channels.push((method, ids));
        Ok(ids)
    }

    /// Writes one message per channel for `f`.
    pub fn write(&mut self, f: &Frame<'_>) -> Result<()> {
        let ids = self.channels_of(f.method)?;
        let t_ns = (f64::from(f.tick) * self.dt_ns).round() as u64;
        let stamp = time(t_ns);
        let messages = [
            particles(f, &stamp),
            poses(&stamp, f.true_poses.iter().copied()),
            poses(
                &stamp,
                (0..f.belief.layout.n_agents).map(|i| f.belief.agent_mean(i)),
            ),
            scene(f, &stamp),
            json!({
                "tick": f.tick,
                "target_err_m": f.target_err_m,
                "agent_err_m": f.agent_err_m,
                "n_eff": f.n_eff,
                "resampled": f.resampled,
            }),
            json!({
                "tick": f.tick,
                "samples": f.samples.iter().enumerate().filter(|(_, s)| f.tick > 0 && s.1.is_some())
                    .map(|(i, (bank_rad, snr))| json!({"agent": i, "bank_rad": bank_rad, "snr": snr}))
                    .collect::<Vec<_>>(),
            }),
            json!({"tick": f.tick, "bank_rad": f.controls}),
        ];
        for (&channel_id, msg) in ids.iter().zip(&messages) {
            let data = serde_json::to_vec(msg).expect("a message serializes");
            self.writer.write_to_known_channel(
                &MessageHeader {
                    channel_id,
                    sequence: self.sequence,
                    log_time: t_ns,
                    publish_time: t_ns,
                },
                &data,
            )?;
            self.sequence += 1;
        }
        Ok(())
    }

    /// Writes the summary and index and returns the sink.
    pub fn finish(mut self) -> Result<W> {
        self.writer.finish().context("failed to finish the MCAP file")?;
        Ok(self.writer.into_inner())
    }
}

fn time(t_ns: u64) -> Value {
    json!({"sec": t_ns / 1_000_000_000, "nsec": t_ns % 1_000_000_000})
}

fn pose_json(x: f64, y: f64, yaw: f64) -> Value {
    json!({
        "position": {"x": x, "y": y, "z": 0.0},
        "orientation": {"x": 0.0, "y": 0.0, "z": (yaw / 2.0).sin(), "w": (yaw / 2.0).cos()},
    })
}

/// The particles as x, y, z (0) and weight, each a little-endian f32, 16 bytes a point.
fn particles(f: &Frame<'_>, stamp: &Value) -> Value {
    let b = &f.belief;
    let mut data = Vec::with_capacity(16 * b.weights().len());
    for ((x, y), w) in b.theta_x().iter().zip(b.theta_y()).zip(b.weights()) {
        for v in [*x as f32, *y as f32, 0.0, *w as f32] {
            data.extend_from_slice(&v.to_le_bytes());
        }
    }
    const FLOAT32: u32 = 7;
    let fields: Vec<Value> = ["x", "y", "z", "weight"]
        .iter()
        .enumerate()
        .map(|(c, name)| json!({"name": name, "offset": 4 * c, "type": FLOAT32}))
        .collect();
    json!({
        "timestamp": stamp,
        "frame_id": FRAME,
        "pose": pose_json(0.0, 0.0, 0.0),
        "point_stride": 16,
        "fields": fields,
        "data": base64(&data),
    })
}

/// Poses with a known position (a lost or unreported agent is left out).
fn poses(stamp: &Value, poses: impl Iterator<Item = Pose>) -> Value {
    json!({
        "timestamp": stamp,
        "frame_id": FRAME,
        "poses": poses.filter(|p| p.x.is_finite() && p.y.is_finite())
            .map(|p| pose_json(p.x, p.y, if p.z.is_finite() { p.z } else { 0.0 }))
            .collect::<Vec<_>>(),
    })
}

/// A flat ellipsoid over the 2σ ellipse of the position covariance `cov` at `c`.
fn ellipse(c: Vector2<f64>, cov: &Matrix2<f64>, color: [f64; 4]) -> Value {
    let eig = cov.symmetric_eigen();
    let (a, b) = (eig.eigenvalues[0].max(0.0), eig.eigenvalues[1].max(0.0));
    let v = eig.eigenvectors.column(0);
    let yaw = v.y.atan2(v.x);
    // Diameter 2 · 2σ along each principal axis; a known position draws as a dot.
    let d = |l: f64| (4.0 * l.sqrt()).max(0.05);
    json!({
        "pose": pose_json(c.x, c.y, yaw),
        "size": {"x": d(a), "y": d(b), "z": 0.01},
        "color": {"r": color[0], "g": color[1], "b": color[2], "a": color[3]},
    })
}

fn dot(c: Vector2<f64>, diameter: f64, color: [f64; 4]) -> Value {
    json!({
        "pose": pose_json(c.x, c.y, 0.0),
        "size": {"x": diameter, "y": diameter, "z": diameter},
        "color": {"r": color[0], "g": color[1], "b": color[2], "a": color[3]},
    })
}

fn entity(stamp: &Value, id: String, spheres: Vec<Value>) -> Value {
    json!({
        "timestamp": stamp,
        "frame_id": FRAME,
        "id": id,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": false,
        "metadata": [],
        "arrows": [], "cubes": [], "spheres": spheres, "cylinders": [], "lines": [],
        "triangles": [], "texts": [], "models": [],
    })
}

/// The true target (green), the estimate with its 2σ ellipse (red) and each agent's
/// 2σ position ellipse (blue); every entity keeps its id, so each tick replaces the last.
fn scene(f: &Frame<'_>, stamp: &Value) -> Value {
    const GREEN: [f64; 4] = [0.1, 0.7, 0.2, 1.0];
    const RED: [f64; 4] = [0.85, 0.15, 0.15, 1.0];
    const RED_SHADE: [f64; 4] = [0.85, 0.15, 0.15, 0.25];
    const BLUE_SHADE: [f64; 4] = [0.2, 0.35, 0.9, 0.3];
    let b = &f.belief;
    let mut entities = vec![
        entity(stamp, "target/true".into(), vec![dot(f.true_target, 0.8, GREEN)]),
        entity(
            stamp,
            "target/estimate".into(),
            vec![
                dot(b.target_mean(), 0.6, RED),
                ellipse(b.target_mean(), &b.target_cov(), RED_SHADE),
            ],
        ),
    ];
    for i in 0..b.layout.n_agents {
        let (mean, cov) = b.agent_moments(i);
        let cov_xy = cov.fixed_view::<2, 2>(0, 0).into_owned();
        entities.push(entity(
            stamp,
            format!("agent/{i}/2sigma"),
            vec![ellipse(mean.xy(), &cov_xy, BLUE_SHADE)],
        ));
    }
    json!({"deletions": [], "entities": entities})
}

/// Standard base64 with padding (RFC 4648), as JSON carries `bytes` fields.
pub fn base64(bytes: &[u8]) -> String {
    const A: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for c in bytes.chunks(3) {
        let n = (u32::from(c[0]) << 16)
            | (u32::from(*c.get(1).unwrap_or(&0)) << 8)
            | u32::from(*c.get(2).unwrap_or(&0));
        for (k, shift) in [18, 12, 6, 0].into_iter().enumerate() {
            if k <= c.len() {
                out.push(A[(n >> shift & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

fn number() -> Value {
    json!({"type": "number"})
}

fn time_schema() -> Value {
    json!({"type": "object", "title": "time",
        "properties": {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}},
        "required": ["sec", "nsec"]})
}

fn object(title: &str, fields: &[(&str, Value)]) -> Value {
    let props: serde_json::Map<String, Value> =
        fields.iter().map(|(k, v)| (k.to_string(), v.clone())).collect();
    let required: Vec<&str> = fields.iter().map(|(k, _)| *k).collect();
    let mut o = json!({"type": "object", "properties": props, "required": required});
    if !title.is_empty() {
        o["title"] = json!(title);
    }
    o
}

fn pose_schema() -> Value {
    let v3 = object(
        "foxglove.Vector3",
        &[("x", number()), ("y", number()), ("z", number())],
    );
    let q = object(
        "foxglove.Quaternion",
        &[("x", number()), ("y", number()), ("z", number()), ("w", number())],
    );
    object("foxglove.Pose", &[("position", v3), ("orientation", q)])
}

fn array(items: Value) -> Value {
    json!({"type": "array", "items": items})
}

/// The JSON schema of `name` (a name of [`CHANNELS`]).
pub fn schema_json(name: &str) -> Value {
    let string = json!({"type": "string"});
    let integer = json!({"type": "integer"});
    let mut s = match name {
        "foxglove.PointCloud" => object(
            "",
            &[
                ("timestamp", time_schema()),
                ("frame_id", string),
                ("pose", pose_schema()),
                ("point_stride", json!({"type": "integer", "minimum": 0})),
                (
                    "fields",
                    array(object(
                        "foxglove.PackedElementField",
                        &[
                            ("name", json!({"type": "string"})),
                            ("offset", integer.clone()),
                            ("type", integer),
                        ],
                    )),
                ),
                ("data", json!({"type": "string", "contentEncoding": "base64"})),
            ],
        ),
        "foxglove.PosesInFrame" => object(
            "",
            &[
                ("timestamp", time_schema()),
                ("frame_id", string),
                ("poses", array(pose_schema())),
            ],
        ),
        "foxglove.SceneUpdate" => {
            let color = object(
                "foxglove.Color",
                &[("r", number()), ("g", number()), ("b", number()), ("a", number())],
            );
            let v3 = object(
                "foxglove.Vector3",
                &[("x", number()), ("y", number()), ("z", number())],
            );
            let sphere = object(
                "foxglove.SpherePrimitive",
                &[("pose", pose_schema()), ("size", v3), ("color", color)],
            );
            let empty = array(json!({"type": "object"}));
            let entity = object(
                "foxglove.SceneEntity",
                &[
                    ("timestamp", time_schema()),
                    ("frame_id", string.clone()),
                    ("id", string),
                    ("lifetime", time_schema()),
                    ("frame_locked", json!({"type": "boolean"})),
                    ("metadata", empty.clone()),
                    ("arrows", empty.clone()),
                    ("cubes", empty.clone()),
                    ("spheres", array(sphere)),
                    ("cylinders", empty.clone()),
                    ("lines", empty.clone()),
                    ("triangles", empty.clone()),
                    ("texts", empty.clone()),
                    ("models", empty.clone()),
                ],
            );
            object("", &[("deletions", empty), ("entities", array(entity))])
        }
        "swarmloc.Errors" => object(
            "",
            &[
                ("tick", json!({"type": "integer"})),
                ("target_err_m", number()),
                ("agent_err_m", json!({"type": ["number", "null"]})),
                ("n_eff", number()),
                ("resampled", json!({"type": "boolean"})),
            ],
        ),
        "swarmloc.Samples" => object(
            "",
            &[
                ("tick", json!({"type": "integer"})),
                (
                    "samples",
                    array(object(
                        "",
                        &[
                            ("agent", json!({"type": "integer"})),
                            ("bank_rad", number()),
                            ("snr", number()),
                        ],
                    )),
                ),
            ],
        ),
        "swarmloc.Controls" => object(
            "",
            &[
                ("tick", json!({"type": "integer"})),
                ("bank_rad", array(json!({"type": ["number", "null"]}))),
            ],
        ),
        other => unreachable!("no schema named {other}"),
    };
    s["title"] = json!(name);
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base64_matches_rfc_4648_test_vectors() {
        for (raw, enc) in [
            ("", ""),
            ("f", "Zg=="),
            ("fo", "Zm8="),
            ("foo", "Zm9v"),
            ("foob", "Zm9vYg=="),
            ("fooba", "Zm9vYmE="),
            ("foobar", "Zm9vYmFy"),
        ] {
            assert_eq!(base64(raw.as_bytes()), enc);
        }
    }

    #[test]
    fn every_channel_has_a_schema_titled_by_its_name() {
        for (_, name) in CHANNELS {
            assert_eq!(schema_json(name)["title"], name);
        }
    }
}

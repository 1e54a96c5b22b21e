//! The channels of a run as Foxglove shows it, and each tick's messages on them, encoded
//! once: the MCAP file ([`super::mcapfile`]) and the live view (`launch --foxglove`)
//! write the same bytes.
//!
//! Every channel of a method sits under `/<method>/`, in the frame `map` (x east,
//! y north, metres), one message per channel per trace row (ticks 0..=T), stamped with
//! the tick's simulated time (tick · dt). The `foxglove.*` channels are protobuf in
//! Foxglove's official schemas, taken with their encoders from Foxglove's SDK (the
//! `foxglove` crate); the project's own channels (`swarmloc.*`) are JSON in JSON
//! schemas that Foxglove's JSON-schema parser accepts: no union types, every object
//! with its `properties`. A number that is not known (NaN in `trace.csv`: an agent
//! error with no known true position, a bank angle the planner did not command) is
//! left out of its message rather than written as `null`, and each schema says so.
//!
//! No clock is read: the same frames give the same bytes.

use foxglove::Encode;
use foxglove::messages::{
    Color, FrameTransform, FrameTransforms, PackedElementField, PointCloud, Pose as FgPose, PosesInFrame,
    Quaternion, SceneEntity, SceneUpdate, SpherePrimitive, Timestamp, Vector3,
    packed_element_field::NumericType,
};
use nalgebra::{Matrix2, Vector2};
use serde_json::{Map, Value, json};
use swarmloc_common::{BeliefView, Method, Pose};

/// The frame every message is in.
pub const FRAME: &str = "map";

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
    /// The bank angles of `trace.csv`'s `u_i` (NaN where unknown).
    pub controls: &'a [f64],
    /// Per agent: the bank angle the filter predicted with and the SNR (None if absent).
    pub samples: &'a [(f64, Option<f64>)],
}

/// A channel's schema: name, encoding and data, as MCAP and Foxglove's WebSocket
/// protocol carry it.
#[derive(Debug, Clone)]
pub struct SchemaSpec {
    pub name: String,
    pub encoding: String,
    pub data: Vec<u8>,
}

/// One channel of a method.
#[derive(Debug, Clone, Copy)]
pub struct Channel {
    /// The topic under `/<method>/`.
    pub topic: &'static str,
    /// The schema name (`foxglove.PointCloud`, `swarmloc.Errors`, …).
    pub schema: &'static str,
}

impl Channel {
    /// `/<method>/<topic>`.
    pub fn topic_of(&self, method: Method) -> String {
        format!("/{method}/{}", self.topic)
    }

    /// `protobuf` for Foxglove's schemas, `json` for the project's.
    pub fn message_encoding(&self) -> &'static str {
        if self.schema.starts_with("foxglove.") {
            "protobuf"
        } else {
            "json"
        }
    }

    /// The schema: Foxglove's (from the SDK) or the project's JSON schema.
    pub fn schema_spec(&self) -> SchemaSpec {
        fn sdk<T: Encode>() -> SchemaSpec {
            let s = T::get_schema().expect("a Foxglove message type has a schema");
            SchemaSpec {
                name: s.name,
                encoding: s.encoding,
                data: s.data.into_owned(),
            }
        }
        match self.schema {
            "foxglove.PointCloud" => sdk::<PointCloud>(),
            "foxglove.PosesInFrame" => sdk::<PosesInFrame>(),
            "foxglove.SceneUpdate" => sdk::<SceneUpdate>(),
            "foxglove.FrameTransforms" => sdk::<FrameTransforms>(),
            own => SchemaSpec {
                name: own.to_string(),
                encoding: "jsonschema".to_string(),
                data: serde_json::to_vec(&json_schema(own)).expect("a schema serializes"),
            },
        }
    }
}

/// The channels of one method, in the order they are added and written.
pub const CHANNELS: [Channel; 8] = [
    Channel {
        topic: "particles",
        schema: "foxglove.PointCloud",
    },
    Channel {
        topic: "poses/true",
        schema: "foxglove.PosesInFrame",
    },
    Channel {
        topic: "poses/estimated",
        schema: "foxglove.PosesInFrame",
    },
    Channel {
        topic: "scene",
        schema: "foxglove.SceneUpdate",
    },
    Channel {
        topic: "transforms",
        schema: "foxglove.FrameTransforms",
    },
    Channel {
        topic: "errors",
        schema: "swarmloc.Errors",
    },
    Channel {
        topic: "samples",
        schema: "swarmloc.Samples",
    },
    Channel {
        topic: "controls",
        schema: "swarmloc.Controls",
    },
];

/// The tick's log time in ns: tick · dt.
pub fn log_time_ns(tick: u32, dt_s: f64) -> u64 {
    (f64::from(tick) * dt_s * 1e9).round() as u64
}

/// The frame id of agent `i`'s estimated (`estimated`) or true (`true`) pose.
pub fn agent_frame(method: Method, i: usize, which: &str) -> String {
    format!("{method}/agent{i}/{which}")
}

/// The messages of `f`, one per channel of [`CHANNELS`], in that order.
pub fn encode(f: &Frame<'_>, t_ns: u64) -> [Vec<u8>; CHANNELS.len()] {
    let stamp = Some(Timestamp::new(
        (t_ns / 1_000_000_000) as u32,
        (t_ns % 1_000_000_000) as u32,
    ));
    let n_v = f.belief.layout.n_agents;
    let estimated: Vec<Pose> = (0..n_v).map(|i| f.belief.agent_mean(i)).collect();
    [
        protobuf(&particles(f, stamp)),
        protobuf(&poses(stamp, f.true_poses)),
        protobuf(&poses(stamp, &estimated)),
        protobuf(&scene(f, stamp)),
        protobuf(&transforms(f, stamp, &estimated)),
        json_bytes(&errors(f)),
        json_bytes(&samples(f)),
        json_bytes(&controls(f)),
    ]
}

fn protobuf<T: Encode>(m: &T) -> Vec<u8> {
    let mut buf = Vec::with_capacity(m.encoded_len().unwrap_or(0));
    m.encode(&mut buf)
        .unwrap_or_else(|_| unreachable!("a Vec grows: protobuf encoding cannot fail"));
    buf
}

fn json_bytes(v: &Value) -> Vec<u8> {
    serde_json::to_vec(v).expect("a message serializes")
}

fn pose(x: f64, y: f64, yaw: f64) -> FgPose {
    FgPose {
        position: Some(Vector3 { x, y, z: 0.0 }),
        orientation: Some(yaw_quaternion(yaw)),
    }
}

fn yaw_quaternion(yaw: f64) -> Quaternion {
    Quaternion {
        x: 0.0,
        y: 0.0,
        z: (yaw / 2.0).sin(),
        w: (yaw / 2.0).cos(),
    }
}

fn known(p: &Pose) -> bool {
    p.x.is_finite() && p.y.is_finite()
}

fn heading(p: &Pose) -> f64 {
    if p.z.is_finite() { p.z } else { 0.0 }
}

/// The particles as x, y, z (0) and weight, each a little-endian f32, 16 bytes a point.
fn particles(f: &Frame<'_>, timestamp: Option<Timestamp>) -> PointCloud {
    let b = &f.belief;
    let mut data = Vec::with_capacity(16 * b.weights().len());
    for ((x, y), w) in b.theta_x().iter().zip(b.theta_y()).zip(b.weights()) {
        for v in [*x as f32, *y as f32, 0.0, *w as f32] {
            data.extend_from_slice(&v.to_le_bytes());
        }
    }
    PointCloud {
        timestamp,
        frame_id: FRAME.to_string(),
        pose: Some(pose(0.0, 0.0, 0.0)),
        point_stride: 16,
        fields: ["x", "y", "z", "weight"]
            .iter()
            .enumerate()
            .map(|(c, name)| PackedElementField {
                name: (*name).to_string(),
                offset: 4 * c as u32,
                r#type: NumericType::Float32 as i32,
            })
            .collect(),
        data: data.into(),
    }
}

/// Poses with a known position (a lost or unreported agent is left out).
fn poses(timestamp: Option<Timestamp>, poses: &[Pose]) -> PosesInFrame {
    PosesInFrame {
        timestamp,
        frame_id: FRAME.to_string(),
        poses: poses
            .iter()
            .filter(|p| known(p))
            .map(|p| pose(p.x, p.y, heading(p)))
            .collect(),
    }
}

/// Each agent's estimated and true frame under `map` (a true pose not known this
/// tick gets no transform: its frame keeps the last one).
fn transforms(f: &Frame<'_>, timestamp: Option<Timestamp>, estimated: &[Pose]) -> FrameTransforms {
    let tf = |p: &Pose, child: String| FrameTransform {
        timestamp,
        parent_frame_id: FRAME.to_string(),
        child_frame_id: child,
        translation: Some(Vector3 {
            x: p.x,
            y: p.y,
            z: 0.0,
        }),
        rotation: Some(yaw_quaternion(heading(p))),
    };
    let mut transforms = Vec::with_capacity(2 * estimated.len());
    for (i, p) in estimated.iter().enumerate() {
        transforms.push(tf(p, agent_frame(f.method, i, "estimated")));
        if let Some(t) = f.true_poses.get(i).filter(|t| known(t)) {
            transforms.push(tf(t, agent_frame(f.method, i, "true")));
        }
    }
    FrameTransforms { transforms }
}

fn color(c: [f64; 4]) -> Option<Color> {
    Some(Color {
        r: c[0],
        g: c[1],
        b: c[2],
        a: c[3],
    })
}

/// A flat sphere over the 2σ ellipse of the position covariance `cov` at `c`.
fn ellipse(c: Vector2<f64>, cov: &Matrix2<f64>, rgba: [f64; 4]) -> SpherePrimitive {
    let eig = cov.symmetric_eigen();
    let (a, b) = (eig.eigenvalues[0].max(0.0), eig.eigenvalues[1].max(0.0));
    let v = eig.eigenvectors.column(0);
    let yaw = v.y.atan2(v.x);
    // Diameter 2 · 2σ along each principal axis; a known position draws as a dot.
    let d = |l: f64| (4.0 * l.sqrt()).max(0.05);
    SpherePrimitive {
        pose: Some(pose(c.x, c.y, yaw)),
        size: Some(Vector3 {
            x: d(a),
            y: d(b),
            z: 0.01,
        }),
        color: color(rgba),
    }
}

fn dot(c: Vector2<f64>, diameter: f64, rgba: [f64; 4]) -> SpherePrimitive {
    SpherePrimitive {
        pose: Some(pose(c.x, c.y, 0.0)),
        size: Some(Vector3 {
            x: diameter,
            y: diameter,
            z: diameter,
        }),
        color: color(rgba),
    }
}

fn entity(timestamp: Option<Timestamp>, id: String, spheres: Vec<SpherePrimitive>) -> SceneEntity {
    SceneEntity {
        timestamp,
        frame_id: FRAME.to_string(),
        id,
        spheres,
        ..Default::default()
    }
}

/// The true target (green), the estimate with its 2σ ellipse (red) and each agent's
/// 2σ position ellipse (blue); every entity keeps its id, so each tick replaces the last.
fn scene(f: &Frame<'_>, timestamp: Option<Timestamp>) -> SceneUpdate {
    const GREEN: [f64; 4] = [0.1, 0.7, 0.2, 1.0];
    const RED: [f64; 4] = [0.85, 0.15, 0.15, 1.0];
    const RED_SHADE: [f64; 4] = [0.85, 0.15, 0.15, 0.25];
    const BLUE_SHADE: [f64; 4] = [0.2, 0.35, 0.9, 0.3];
    let b = &f.belief;
    let mut entities = vec![
        entity(
            timestamp,
            "target/true".into(),
            vec![dot(f.true_target, 0.8, GREEN)],
        ),
        entity(
            timestamp,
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
            timestamp,
            format!("agent/{i}/2sigma"),
            vec![ellipse(mean.xy(), &cov_xy, BLUE_SHADE)],
        ));
    }
    SceneUpdate {
        deletions: Vec::new(),
        entities,
    }
}

/// An object of the known numbers among `fields` (NaN and ±∞ are left out).
fn object(fields: &[(&str, Value)]) -> Value {
    let mut o = Map::new();
    for (k, v) in fields {
        if v.is_null() {
            continue;
        }
        o.insert((*k).to_string(), v.clone());
    }
    Value::Object(o)
}

/// `x` as a JSON number, or null (left out by [`object`]) if it is not finite.
fn num(x: f64) -> Value {
    serde_json::Number::from_f64(x).map_or(Value::Null, Value::Number)
}

fn errors(f: &Frame<'_>) -> Value {
    object(&[
        ("tick", json!(f.tick)),
        ("target_err_m", num(f.target_err_m)),
        ("agent_err_m", num(f.agent_err_m)),
        ("n_eff", num(f.n_eff)),
        ("resampled", json!(f.resampled)),
    ])
}

fn samples(f: &Frame<'_>) -> Value {
    let used: Vec<Value> = f
        .samples
        .iter()
        .enumerate()
        .filter_map(|(i, (bank_rad, snr))| {
            let snr = snr.filter(|_| f.tick > 0)?;
            Some(object(&[
                ("agent", json!(i)),
                ("bank_rad", num(*bank_rad)),
                ("snr", num(snr)),
            ]))
        })
        .collect();
    json!({"tick": f.tick, "samples": used})
}

fn controls(f: &Frame<'_>) -> Value {
    let known: Vec<Value> = f
        .controls
        .iter()
        .enumerate()
        .filter(|(_, u)| u.is_finite())
        .map(|(i, u)| json!({"agent": i, "bank_rad": u}))
        .collect();
    json!({"tick": f.tick, "controls": known})
}

fn typed(t: &str, description: &str) -> Value {
    if description.is_empty() {
        json!({"type": t})
    } else {
        json!({"type": t, "description": description})
    }
}

fn object_schema(title: &str, description: &str, props: &[(&str, Value)], required: &[&str]) -> Value {
    let properties: Map<String, Value> = props.iter().map(|(k, v)| ((*k).to_string(), v.clone())).collect();
    let mut o = json!({"type": "object", "properties": properties, "required": required});
    if !title.is_empty() {
        o["title"] = json!(title);
    }
    if !description.is_empty() {
        o["description"] = json!(description);
    }
    o
}

/// The JSON schema of the project's channel `name` (`swarmloc.*` of [`CHANNELS`]).
pub fn json_schema(name: &str) -> Value {
    match name {
        "swarmloc.Errors" => object_schema(
            name,
            "one trace row's errors and effective sample size",
            &[
                ("tick", typed("integer", "")),
                (
                    "target_err_m",
                    typed("number", "distance of the estimate to the true target (m)"),
                ),
                (
                    "agent_err_m",
                    typed(
                        "number",
                        "mean position error over the agents whose true pose is known (m); left out \
                         when none is",
                    ),
                ),
                ("n_eff", typed("number", "effective sample size after the update")),
                ("resampled", typed("boolean", "")),
            ],
            &["tick", "resampled"],
        ),
        "swarmloc.Samples" => object_schema(
            name,
            "the samples the filter used this tick; a missing or lost agent's sample is not in the array",
            &[
                ("tick", typed("integer", "")),
                (
                    "samples",
                    json!({"type": "array", "items": object_schema(
                        "",
                        "",
                        &[
                            ("agent", typed("integer", "")),
                            ("bank_rad", typed("number", "the bank angle applied (rad)")),
                            ("snr", typed("number", "the SNR reading")),
                        ],
                        &["agent", "bank_rad", "snr"],
                    )}),
                ),
            ],
            &["tick", "samples"],
        ),
        "swarmloc.Controls" => object_schema(
            name,
            "the bank angles of trace.csv's u_i; an agent whose angle is not known is not in the array",
            &[
                ("tick", typed("integer", "")),
                (
                    "controls",
                    json!({"type": "array", "items": object_schema(
                        "",
                        "",
                        &[("agent", typed("integer", "")), ("bank_rad", typed("number", "rad"))],
                        &["agent", "bank_rad"],
                    )}),
                ),
            ],
            &["tick", "controls"],
        ),
        other => unreachable!("no project schema named {other}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// What Foxglove's JSON-schema channel parser refuses: an object without
    /// `properties`, a `type` that is not one string, an array without typed items.
    fn foxglove_parser_accepts(s: &Value) -> Result<(), String> {
        match s["type"].as_str() {
            Some("object") => {
                let props = s["properties"]
                    .as_object()
                    .ok_or("an object schema without properties")?;
                props.values().try_for_each(foxglove_parser_accepts)
            }
            Some("array") => foxglove_parser_accepts(&s["items"]),
            Some("number" | "integer" | "boolean" | "string") => Ok(()),
            _ => Err(format!("unsupported type {}", s["type"])),
        }
    }

    #[test]
    fn every_project_schema_is_one_foxglove_parses() {
        for c in CHANNELS.iter().filter(|c| c.message_encoding() == "json") {
            let s = json_schema(c.schema);
            assert_eq!(s["title"], c.schema);
            foxglove_parser_accepts(&s).unwrap_or_else(|e| panic!("{}: {e}", c.schema));
        }
    }

    #[test]
    fn foxglove_channels_carry_the_sdks_protobuf_schemas() {
        for c in CHANNELS.iter().filter(|c| c.message_encoding() == "protobuf") {
            let s = c.schema_spec();
            assert_eq!((s.name.as_str(), s.encoding.as_str()), (c.schema, "protobuf"));
            assert!(!s.data.is_empty());
        }
    }

    #[test]
    fn an_unknown_number_is_left_out_not_written_as_null() {
        let v = object(&[("a", num(f64::NAN)), ("b", num(1.5)), ("c", num(f64::INFINITY))]);
        assert_eq!(v, json!({"b": 1.5}));
    }
}

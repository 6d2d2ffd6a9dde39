//! The Foxglove layouts in `foxglove/` are valid layout JSON, and every topic and message path
//! they reference exists in a real log of their task: the topic is a channel of the file and
//! each field of the path is a field of the channel's protobuf schema (read from the
//! FileDescriptorSet stored in the file); joint filters name joints the log's `/sim/joints`
//! carries, which are joints of the task's MJCF.

mod common;

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use prost::Message as _;
use prost_types::field_descriptor_proto::Type;
use prost_types::{DescriptorProto, FileDescriptorSet};
use serde_json::Value;

/// A channel's schema: its message type and every message type it can reach.
struct Schema {
    root: String,
    types: BTreeMap<String, DescriptorProto>,
}

fn load_types(set: &FileDescriptorSet) -> BTreeMap<String, DescriptorProto> {
    fn add(prefix: &str, m: &DescriptorProto, out: &mut BTreeMap<String, DescriptorProto>) {
        let name = format!("{prefix}.{}", m.name());
        for nested in &m.nested_type {
            add(&name, nested, out);
        }
        out.insert(name, m.clone());
    }
    let mut out = BTreeMap::new();
    for f in &set.file {
        let prefix = if f.package().is_empty() {
            String::new()
        } else {
            format!(".{}", f.package())
        };
        for m in &f.message_type {
            add(&prefix, m, &mut out);
        }
    }
    out
}

/// Channels of a log: topic -> schema.
fn channels(path: &Path) -> BTreeMap<String, Schema> {
    let bytes = std::fs::read(path).unwrap();
    let summary = mcap::read::Summary::read(&bytes).unwrap().unwrap();
    summary
        .channels
        .values()
        .map(|c| {
            let s = c.schema.as_ref().expect("schema");
            assert_eq!(s.encoding, "protobuf", "{}", c.topic);
            let set = FileDescriptorSet::decode(&s.data[..]).unwrap();
            (
                c.topic.clone(),
                Schema {
                    root: format!(".{}", s.name),
                    types: load_types(&set),
                },
            )
        })
        .collect()
}

/// Joint names in the first `/sim/joints` message of a log.
fn logged_joint_names(path: &Path) -> BTreeSet<String> {
    let bytes = std::fs::read(path).unwrap();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        if m.channel.topic == "/sim/joints" {
            let js =
                <foxglove::messages::JointStates as foxglove::Decode>::decode(&m.data[..]).unwrap();
            return js.joints.into_iter().map(|j| j.name).collect();
        }
    }
    panic!("{}: no /sim/joints message", path.display());
}

/// Joint names declared in an MJCF file.
fn mjcf_joints(model: &str) -> BTreeSet<String> {
    let xml = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join(model)).unwrap();
    xml.split("<joint ")
        .skip(1)
        .filter_map(|tag| {
            let rest = tag.split_once("name=\"")?.1;
            Some(rest.split_once('"')?.0.to_string())
        })
        .collect()
}

/// Checks a Foxglove message path such as `/sim/joints.joints[:]{name=="joint0"}.position`
/// against the schemas; returns the names used in `{name==...}` filters.
fn check_path(path: &str, chans: &BTreeMap<String, Schema>) -> Vec<String> {
    let (topic, fields) = path
        .split_once('.')
        .unwrap_or_else(|| panic!("{path}: no field"));
    let schema = chans
        .get(topic)
        .unwrap_or_else(|| panic!("{path}: topic {topic} is not a channel of the log"));
    let mut ty = schema.root.clone();
    let mut filters = Vec::new();
    for seg in fields.split('.') {
        let (name, rest) = seg.split_at(seg.find(['[', '{']).unwrap_or(seg.len()));
        let msg = &schema.types[&ty];
        let field = msg
            .field
            .iter()
            .find(|f| f.name() == name)
            .unwrap_or_else(|| panic!("{path}: {ty} has no field {name}"));
        let repeated = field.label() == prost_types::field_descriptor_proto::Label::Repeated;
        if rest.contains('[') {
            assert!(repeated, "{path}: {name} is indexed but not repeated");
        }
        if field.r#type() == Type::Message {
            ty = field.type_name().to_string();
        } else {
            ty = String::new();
        }
        if let Some(filter) = rest.split_once('{').map(|(_, f)| f.trim_end_matches('}')) {
            let (key, value) = filter.split_once("==").expect("filter key==value");
            let elem = &schema.types[&ty];
            assert!(
                elem.field.iter().any(|f| f.name() == key),
                "{path}: {ty} has no field {key} to filter on"
            );
            filters.push(value.trim_matches('"').to_string());
        }
    }
    assert!(
        ty.is_empty(),
        "{path}: ends on a message, not a plottable field"
    );
    filters
}

/// Panel ids of a layout tree.
fn leaves(v: &Value, out: &mut Vec<String>) {
    match v {
        Value::String(s) => out.push(s.clone()),
        Value::Object(o) => {
            assert!(
                ["row", "column"].contains(&o["direction"].as_str().unwrap()),
                "{v}"
            );
            leaves(&o["first"], out);
            leaves(&o["second"], out);
        }
        _ => panic!("bad layout tree node {v}"),
    }
}

fn check_layout(env: &str, joints_model: &str) {
    let layout_path = Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("foxglove/{env}.json"));
    let layout: Value =
        serde_json::from_str(&std::fs::read_to_string(&layout_path).unwrap()).unwrap();
    let out = common::scratch("offbpg-layout", env);
    let o = common::run(&[
        "train",
        "--env",
        env,
        "--budget",
        "10",
        "--log-every",
        "1",
        "--out",
        out.to_str().unwrap(),
        "-q",
    ]);
    assert!(o.status.success(), "{}", common::stderr(&o));
    let log = out.join("episodes.mcap");
    let chans = channels(&log);
    let logged_joints = logged_joint_names(&log);
    let _ = std::fs::remove_dir_all(&out);
    let joints = mjcf_joints(joints_model);
    assert!(
        logged_joints.is_subset(&joints) && !logged_joints.is_empty(),
        "{env}: /sim/joints names {logged_joints:?} vs the MJCF's {joints:?}"
    );

    let panels = layout["configById"].as_object().unwrap();
    let mut ids = Vec::new();
    leaves(&layout["layout"], &mut ids);
    ids.sort();
    let mut configured: Vec<String> = panels.keys().cloned().collect();
    configured.sort();
    assert_eq!(
        ids, configured,
        "{env}: panels in the tree = panels configured"
    );

    let three_d: Vec<&Value> = panels
        .iter()
        .filter(|(k, _)| k.starts_with("3D!"))
        .map(|(_, v)| v)
        .collect();
    assert_eq!(three_d.len(), 1, "{env}: one 3D panel");
    assert_eq!(three_d[0]["followTf"], "world");
    for (topic, cfg) in three_d[0]["topics"].as_object().unwrap() {
        assert!(
            chans.contains_key(topic),
            "{env}: 3D topic {topic} not in the log"
        );
        assert_eq!(cfg["visible"], true);
    }

    let mut plotted = BTreeSet::new();
    let mut joint_filters = BTreeSet::new();
    for (_, p) in panels.iter().filter(|(k, _)| k.starts_with("Plot!")) {
        for path in p["paths"].as_array().unwrap() {
            let value = path["value"].as_str().unwrap();
            for name in check_path(value, &chans) {
                assert!(
                    joints.contains(&name),
                    "{env}: {value}: no joint {name} in the MJCF"
                );
                joint_filters.insert(name);
            }
            plotted.insert(value.split('{').next().unwrap().to_string());
        }
    }
    // What the layouts are for: joints, returns and the BQ variance.
    for needed in [
        "/sim/joints.joints[:]",
        "/rl/episode.episode_return",
        "/train/iteration.bq_variance",
    ] {
        assert!(plotted.contains(needed), "{env}: no plot of {needed}");
    }
    assert!(!joint_filters.is_empty());
}

#[test]
fn reacher_layout_matches_its_log() {
    check_layout("reacher", "models/reacher.xml");
}

#[test]
fn pendulum_layout_matches_its_log() {
    check_layout("pendulum", "models/pendulum.xml");
}

#[test]
fn arm7_layout_matches_its_log() {
    check_layout("arm7", "models/arm7.xml");
}

#[test]
fn a_path_to_a_missing_field_is_caught() {
    let set = FileDescriptorSet::decode(
        &<foxglove::messages::JointStates as foxglove::Encode>::get_schema()
            .unwrap()
            .data[..],
    )
    .unwrap();
    let chans = BTreeMap::from([(
        "/sim/joints".to_string(),
        Schema {
            root: ".foxglove.JointStates".into(),
            types: load_types(&set),
        },
    )]);
    assert_eq!(
        check_path(r#"/sim/joints.joints[:]{name=="a"}.position"#, &chans),
        ["a"]
    );
    for bad in [
        r#"/sim/joints.joints[:]{name=="a"}.torque"#,
        r#"/sim/joints.joints[:]{label=="a"}.position"#,
        "/sim/other.joints",
        "/sim/joints.joints",
    ] {
        let r = std::panic::catch_unwind(|| check_path(bad, &chans));
        assert!(r.is_err(), "{bad} accepted");
    }
}

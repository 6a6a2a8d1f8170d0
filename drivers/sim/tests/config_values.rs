//! Every number in a sensor or scene TOML is checked at load (issue 14, finding 5 and the
//! "Config" class): each numeric key of a complete sensor config and of a scene that uses every
//! key is set in turn to NaN, ±∞ and (where a negative value is meaningless) a negative value,
//! and the load must fail with an error that names the file, the line holding that key and the
//! dotted key itself. Keys whose values may be negative must still accept one, so the checks do
//! not refuse valid files either.
#![allow(clippy::unwrap_used)]

use coax_sim::config::FocusPreset;
use coax_sim::{Scene, SensorConfig, SimError};
use proptest::prelude::*;
use std::path::Path;
use toml::Value;

/// One step into a TOML value.
#[derive(Debug, Clone, PartialEq)]
enum Step {
    Key(String),
    Index(usize),
}

/// A numeric leaf: its path, whether it is an integer, and its dotted name.
#[derive(Debug, Clone)]
struct Leaf {
    path: Vec<Step>,
    integer: bool,
    key: String,
}

impl Leaf {
    /// The TOML key written on the leaf's line (the array's key for an array element).
    fn line_key(&self) -> &str {
        self.path
            .iter()
            .rev()
            .find_map(|s| match s {
                Step::Key(k) => Some(k.as_str()),
                Step::Index(_) => None,
            })
            .unwrap()
    }
}

fn dotted(path: &[Step]) -> String {
    let mut s = String::new();
    for step in path {
        match step {
            Step::Key(k) if s.is_empty() => s.push_str(k),
            Step::Key(k) => {
                s.push('.');
                s.push_str(k);
            }
            Step::Index(i) => s.push_str(&format!("[{i}]")),
        }
    }
    s
}

fn leaves(v: &Value, path: &mut Vec<Step>, out: &mut Vec<Leaf>) {
    match v {
        Value::Float(_) | Value::Integer(_) => {
            out.push(Leaf { path: path.clone(), integer: v.is_integer(), key: dotted(path) })
        }
        Value::Table(t) => {
            for (k, v) in t {
                path.push(Step::Key(k.clone()));
                leaves(v, path, out);
                path.pop();
            }
        }
        Value::Array(a) => {
            for (i, v) in a.iter().enumerate() {
                path.push(Step::Index(i));
                leaves(v, path, out);
                path.pop();
            }
        }
        _ => {}
    }
}

fn numeric_leaves(v: &Value) -> Vec<Leaf> {
    let mut out = Vec::new();
    leaves(v, &mut Vec::new(), &mut out);
    out
}

fn with_leaf(doc: &Value, leaf: &Leaf, new: Value) -> String {
    let mut doc = doc.clone();
    let mut v = &mut doc;
    for step in &leaf.path {
        v = match step {
            Step::Key(k) => v.get_mut(k.as_str()).unwrap(),
            Step::Index(i) => v.get_mut(*i).unwrap(),
        };
    }
    *v = new;
    toml::to_string(&doc).unwrap()
}

/// What a bad value is replaced with: a float, or for an integer key the integer -1 when the
/// value is negative (a float in an integer key is a type error, also to be reported at the key).
fn bad_value(leaf: &Leaf, x: f64) -> Value {
    if leaf.integer && x.is_finite() { Value::Integer(-1) } else { Value::Float(x) }
}

/// The load of `text` must fail at `leaf`'s key and line of `file`.
fn assert_refused_at(result: Result<(), SimError>, text: &str, file: &Path, leaf: &Leaf, what: &str) {
    match result {
        Err(SimError::Toml { location, message }) => {
            assert_eq!(location.path, file, "{what}");
            assert_eq!(location.field, leaf.key, "{what}: {message}");
            let line = text.lines().nth(location.line - 1).unwrap_or_default();
            assert!(
                line.trim_start().starts_with(leaf.line_key()),
                "{what}: error at line {} `{line}`, not at `{}`: {message}",
                location.line,
                leaf.line_key()
            );
            let shown = SimError::Toml { location, message }.to_string();
            assert!(shown.starts_with(&format!("{}:", file.display())), "{shown}");
            assert!(shown.contains(&leaf.key), "{shown}");
        }
        Err(other) => panic!("{what}: expected a located TOML error, got {other}"),
        Ok(()) => panic!("{what}: accepted\n{text}"),
    }
}

const SENSOR_FILE: &str = "sensor_prop.toml";
const SCENE_FILE: &str = "scene_prop.toml";

/// Keys of the sensor config whose values may be negative (signed optical quantities, °C).
fn sensor_signed(key: &str) -> bool {
    [
        "optics.cylinder_power_dpt",
        "nonideal.field_curvature_dpt_at_corner",
        "nonideal.tl_power_error_dpt",
        "nonideal.tl_drift_dpt_per_k",
        "nonideal.temperature_c",
        "nonideal.temperature_reference_c",
        "nonideal.pattern_rotation_deg",
    ]
    .contains(&key)
        || key.ends_with(".tl_power_dpt")
        || key.ends_with("_focus_dpt")
}

/// Scene keys whose values may be negative: positions, angles and rates.
fn scene_signed(key: &str) -> bool {
    key.contains(".position_m") || key.contains(".rotation_deg") || key.contains(".motion.")
}

/// Two complete sensor configs: the paper defaults, and the same with `focus.preset = "custom"`
/// and both foci given per sub-range (the only optional numeric keys).
fn sensor_docs() -> Vec<Value> {
    let mut custom = SensorConfig::paper_default();
    custom.focus.preset = FocusPreset::Custom;
    for (sr, (o, e)) in custom.subranges.iter_mut().zip(coax_sim::config::TABLE3_FOCI_DPT) {
        sr.ordinary_focus_dpt = Some(o);
        sr.extraordinary_focus_dpt = Some(e);
    }
    [SensorConfig::paper_default(), custom].iter().map(|c| Value::try_from(c).unwrap()).collect()
}

/// A scene with every kind that has numeric keys and every numeric key.
const SCENE: &str = r#"
name = "every_key"
[[objects]]
kind = "plane"
position_m = [0.0, 0.1, 2.0]
rotation_deg = [5.0, -3.0, 1.0]
size_m = [1.5, 1.0]
[objects.material]
nir_albedo = 0.6
rgb_albedo = [0.5, 0.4, 0.3]
[objects.material.texture]
kind = "noise"
period_m = 0.02
contrast = 0.5
seed = 7
[objects.motion]
velocity_m_per_s = [0.01, 0.0, -0.2]
angular_velocity_deg_per_s = [0.0, 10.0, 0.0]
[[objects]]
kind = "box"
position_m = [0.2, 0.0, 1.0]
size_m = [0.1, 0.2, 0.3]
[[objects]]
kind = "sphere"
position_m = [-0.2, 0.0, 0.8]
radius_m = 0.05
[[objects]]
kind = "cylinder"
radius_m = 0.04
length_m = 0.2
"#;

fn load_sensor(text: &str) -> Result<(), SimError> {
    SensorConfig::from_toml_str(text, Path::new(SENSOR_FILE)).map(drop)
}

fn load_scene(text: &str) -> Result<(), SimError> {
    Scene::from_toml_str(text, Path::new(SCENE_FILE)).map(drop)
}

#[test]
fn the_base_documents_load() {
    for doc in sensor_docs() {
        load_sensor(&toml::to_string(&doc).unwrap()).unwrap();
    }
    load_scene(SCENE).unwrap();
    let scene: Value = toml::from_str(SCENE).unwrap();
    load_scene(&toml::to_string(&scene).unwrap()).unwrap();
    // The walk finds the keys it is meant to cover.
    let sensor_keys: Vec<String> = sensor_docs().iter().flat_map(numeric_leaves).map(|l| l.key).collect();
    for key in [
        "sensor.full_well_e",
        "sensor.gain_dn_per_e",
        "illumination.projector_mean_e",
        "illumination.visible_rgb_e[2]",
        "subranges[1].exposure_us",
        "subranges[2].extraordinary_focus_dpt",
        "patterns[3].frequency_cpd",
        "dmd.mirror_um",
    ] {
        assert!(sensor_keys.iter().any(|k| k == key), "{key} not covered");
    }
    assert!(sensor_keys.len() > 100, "{}", sensor_keys.len());
    let scene_keys: Vec<String> = numeric_leaves(&scene).into_iter().map(|l| l.key).collect();
    assert!(scene_keys.iter().any(|k| k == "objects[0].material.texture.period_m"), "{scene_keys:?}");
    assert!(scene_keys.iter().any(|k| k == "objects[3].length_m"), "{scene_keys:?}");
}

/// Every numeric key of the sensor config, set to NaN, +∞, −∞ and (unless signed) −1.
#[test]
fn every_sensor_number_is_checked_at_its_key() {
    let mut tried = 0;
    for doc in sensor_docs() {
        for leaf in numeric_leaves(&doc) {
            for x in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, -1.0] {
                let text = with_leaf(&doc, &leaf, bad_value(&leaf, x));
                let what = format!("{} = {x}", leaf.key);
                if x == -1.0 && sensor_signed(&leaf.key) {
                    assert!(
                        load_sensor(&text).is_ok(),
                        "{what} is valid but refused: {:?}",
                        load_sensor(&text)
                    );
                } else {
                    assert_refused_at(load_sensor(&text), &text, Path::new(SENSOR_FILE), &leaf, &what);
                }
                tried += 1;
            }
        }
    }
    assert!(tried > 400, "{tried}");
}

/// Every numeric key of a scene, set to NaN, +∞, −∞ and (unless signed) −1.
#[test]
fn every_scene_number_is_checked_at_its_key() {
    let doc: Value = toml::from_str(SCENE).unwrap();
    for leaf in numeric_leaves(&doc) {
        for x in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, -1.0] {
            let text = with_leaf(&doc, &leaf, bad_value(&leaf, x));
            let what = format!("{} = {x}", leaf.key);
            if x == -1.0 && scene_signed(&leaf.key) {
                assert!(load_scene(&text).is_ok(), "{what} is valid but refused: {:?}", load_scene(&text));
            } else {
                assert_refused_at(load_scene(&text), &text, Path::new(SCENE_FILE), &leaf, &what);
            }
        }
    }
}

/// Which file a document is.
#[derive(Debug, Clone, Copy)]
enum Kind {
    Sensor,
    Scene,
}

impl Kind {
    fn file(self) -> &'static str {
        match self {
            Kind::Sensor => SENSOR_FILE,
            Kind::Scene => SCENE_FILE,
        }
    }
    fn signed(self, key: &str) -> bool {
        match self {
            Kind::Sensor => sensor_signed(key),
            Kind::Scene => scene_signed(key),
        }
    }
    fn load(self, text: &str) -> Result<(), SimError> {
        match self {
            Kind::Sensor => load_sensor(text),
            Kind::Scene => load_scene(text),
        }
    }
}

fn bad_number() -> impl Strategy<Value = f64> {
    prop_oneof![
        Just(f64::NAN),
        Just(f64::INFINITY),
        Just(f64::NEG_INFINITY),
        // negatives of any magnitude, down to the smallest normal
        (-300i32..=300, 1.0f64..10.0).prop_map(|(e, m)| -m * 10f64.powi(e)),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    /// Any numeric key of either file, any non-finite or negative value: refused at that key
    /// unless the key is signed and the value finite.
    #[test]
    fn any_bad_number_is_refused_with_its_key(
        which in 0usize..3,
        pick in any::<prop::sample::Index>(),
        x in bad_number(),
    ) {
        let kind = if which < 2 { Kind::Sensor } else { Kind::Scene };
        let doc = match kind {
            Kind::Sensor => sensor_docs().swap_remove(which),
            Kind::Scene => toml::from_str(SCENE).unwrap(),
        };
        let all = numeric_leaves(&doc);
        let leaf = pick.get(&all);
        prop_assume!(!(x.is_finite() && kind.signed(&leaf.key)));
        let text = with_leaf(&doc, leaf, bad_value(leaf, x));
        assert_refused_at(kind.load(&text), &text, Path::new(kind.file()), leaf, &format!("{} = {x}", leaf.key));
    }
}

//! The OpenAPI document's trajectory schema, derived from the autopilot's
//! own `TrajectorySpec` types, says what the validation does: every numeric
//! bound and list length in the schema is where `TrajectorySpec::build_report`
//! starts refusing (naming that field), and its `required` members are the
//! ones serde cannot do without.

use autopilot::geo::GeoPoint;
use autopilot::guidance::{GuidanceError, Limits, TrajectorySpec};
use serde_json::{Value, json};

/// Home of the test vehicle.
fn home() -> GeoPoint {
    GeoPoint::new(59.9, 10.7, 0.0)
}

/// Every kind, every optional member given somewhere, each built with
/// `allow_infeasible` so that only ranges (not the vessel's limits) refuse.
fn examples() -> Vec<Value> {
    vec![
        json!({"kind":"bow","amplitude_m":5,"period_s":40,"center":{"north":0,"east":5},"allow_infeasible":true}),
        json!({"kind":"circle","radius_m":10,"period_s":60,"center":{"north":1,"east":2},"direction":"ccw","start_angle_deg":90,"allow_infeasible":true}),
        json!({"kind":"circle","radius_m":10,"speed_m_s":1.0,"allow_infeasible":true}),
        json!({"kind":"lissajous","amplitude_north_m":5,"amplitude_east_m":5,"period_north_s":40,"period_east_s":20,"phase_north_rad":0.5,"phase_east_rad":-0.5,"center":{"north":0,"east":0},"allow_infeasible":true}),
        json!({"kind":"line","from":{"north":0,"east":0},"to":{"north":20,"east":0},"speed_m_s":1.0,"accel_m_s2":0.2,"allow_infeasible":true}),
        json!({"kind":"line","from":{"lat":59.9,"lon":10.7},"to":{"lat":59.9001,"lon":10.7},"speed_m_s":1.0,"allow_infeasible":true}),
        json!({"kind":"waypoints","speed_m_s":1.0,"accel_m_s2":0.2,"corner_tolerance_m":1.0,"points":[{"north":0,"east":0,"speed_m_s":0.5},{"north":10,"east":0},{"north":10,"east":10}],"allow_infeasible":true}),
        json!({"kind":"waypoints","speed_m_s":1.0,"points":[{"lat":59.9,"lon":10.7,"speed_m_s":0.5},{"lat":59.9001,"lon":10.7}],"allow_infeasible":true}),
        json!({"kind":"samples","samples":[{"t":0,"north":0,"east":0},{"t":10,"north":5,"east":0},{"t":20,"north":5,"east":5}],"allow_infeasible":true}),
    ]
}

fn limits() -> Limits {
    Limits {
        max_speed_m_s: 2.0,
        max_accel_m_s2: 0.5,
    }
}

/// Why the validation refuses `spec`. Unparsable JSON panics.
fn refusal(spec: &Value) -> Result<(), GuidanceError> {
    let s: TrajectorySpec =
        serde_json::from_value(spec.clone()).unwrap_or_else(|e| panic!("{spec}: {e}"));
    s.build_report(&limits(), Some(home())).map(|_| ())
}

/// True when `spec` is refused for a range or a count of `field` (not for
/// a rule between fields, such as increasing times).
fn out_of_range(spec: &Value, field: &str) -> bool {
    match refusal(spec) {
        Err(
            e @ (GuidanceError::OutOfRange { .. }
            | GuidanceError::NotFinite { .. }
            | GuidanceError::TooFew { .. }
            | GuidanceError::TooMany { .. }),
        ) => e.field().as_deref() == Some(field),
        _ => false,
    }
}

struct Doc(Value);

impl Doc {
    fn load() -> Self {
        Self(serde_json::to_value(web_api::openapi()).unwrap())
    }

    /// `schema` with `$ref`s followed.
    fn resolve<'a>(&'a self, mut schema: &'a Value) -> &'a Value {
        while let Some(r) = schema.get("$ref").and_then(Value::as_str) {
            let name = r.strip_prefix("#/components/schemas/").expect(r);
            schema = &self.0["components"]["schemas"][name];
            assert!(schema.is_object(), "dangling {r}");
        }
        schema
    }

    /// The object schema (`oneOf` branch) that describes `value`: the one
    /// whose `kind` enum holds its kind, else whose properties hold all of
    /// its members.
    fn branch<'a>(&'a self, schema: &'a Value, value: &Value) -> &'a Value {
        let schema = self.resolve(schema);
        let Some(branches) = schema.get("oneOf").and_then(Value::as_array) else {
            return schema;
        };
        let obj = value.as_object().expect("an object for a oneOf");
        let fits = |b: &&Value| {
            let b = self.resolve(b);
            let props = &b["properties"];
            match (obj.get("kind"), props.get("kind")) {
                (Some(k), Some(ks)) => ks["enum"].as_array().is_some_and(|e| e.contains(k)),
                _ => obj.keys().all(|k| props.get(k).is_some()),
            }
        };
        let found: Vec<&Value> = branches.iter().filter(fits).collect();
        assert_eq!(found.len(), 1, "one branch of {schema} for {value}");
        self.branch(found[0], value)
    }

    fn trajectory_schema(&self) -> &Value {
        &self.0["paths"]["/api/trajectory"]["put"]["requestBody"]["content"]["application/json"]["schema"]
    }
}

/// A leaf of an example: its JSON pointer, the field name the validation
/// uses (`points[0].north`), and the schema describing it.
struct Leaf<'a> {
    pointer: String,
    field: String,
    schema: &'a Value,
}

fn leaves<'a>(
    doc: &'a Doc,
    schema: &'a Value,
    value: &Value,
    pointer: &str,
    field: &str,
    out: &mut Vec<Leaf<'a>>,
) {
    let schema = doc.branch(schema, value);
    match value {
        Value::Object(m) => {
            for (k, v) in m {
                let sub = &schema["properties"][k];
                assert!(
                    sub.is_object(),
                    "{pointer}/{k} is not in the schema {schema}"
                );
                let f = if field.is_empty() {
                    k.clone()
                } else {
                    format!("{field}.{k}")
                };
                leaves(doc, sub, v, &format!("{pointer}/{k}"), &f, out);
            }
        }
        Value::Array(a) => {
            out.push(Leaf {
                pointer: pointer.to_owned(),
                field: field.to_owned(),
                schema,
            });
            for (i, v) in a.iter().enumerate() {
                leaves(
                    doc,
                    &schema["items"],
                    v,
                    &format!("{pointer}/{i}"),
                    &format!("{field}[{i}]"),
                    out,
                );
            }
        }
        _ => out.push(Leaf {
            pointer: pointer.to_owned(),
            field: field.to_owned(),
            schema,
        }),
    }
}

fn with(spec: &Value, pointer: &str, v: Value) -> Value {
    let mut s = spec.clone();
    *s.pointer_mut(pointer).unwrap() = v;
    s
}

/// `spec` with the coordinate at `pointer` (`.../north`, `.../east` or a
/// sample's `.../t`) set to `v` and every other point of the path moved
/// with it: the same short path, far out (a 100 km path or a 1e7 s one
/// takes seconds to build in a debug build).
fn moved(spec: &Value, pointer: &str, v: f64) -> Value {
    let key = pointer.rsplit('/').next().unwrap();
    let delta = v - spec.pointer(pointer).unwrap().as_f64().unwrap();
    let mut s = spec.clone();
    fn walk(x: &mut Value, key: &str, delta: f64) {
        match x {
            Value::Object(m) if m.contains_key("north") && m.contains_key("east") => {
                if let Some(c) = m.get(key).and_then(Value::as_f64) {
                    m.insert(key.to_owned(), json!(c + delta));
                }
            }
            Value::Object(m) => m.values_mut().for_each(|c| walk(c, key, delta)),
            Value::Array(a) => a.iter_mut().for_each(|c| walk(c, key, delta)),
            _ => {}
        }
    }
    if matches!(key, "north" | "east" | "t") && !pointer.starts_with("/center") {
        walk(&mut s, key, delta);
    }
    *s.pointer_mut(pointer).unwrap() = json!(v);
    s
}

#[test]
fn every_example_is_accepted() {
    for ex in examples() {
        assert_eq!(refusal(&ex), Ok(()), "{ex}");
    }
}

#[test]
fn numeric_bounds_of_the_schema_are_where_validation_refuses() {
    let doc = Doc::load();
    let mut checked = 0;
    for ex in examples() {
        let mut out = Vec::new();
        leaves(&doc, doc.trajectory_schema(), &ex, "", "", &mut out);
        for leaf in out {
            let s = leaf.schema;
            let (f, p) = (leaf.field.as_str(), leaf.pointer.as_str());
            let names_it = |spec: &Value| out_of_range(spec, f);
            if let Some(max) = s["maximum"].as_f64() {
                assert!(
                    !names_it(&moved(&ex, p, max)),
                    "{f} = max {max} refused: {ex}"
                );
                let over = max + max.abs().max(1.0) * 1e-9;
                assert!(
                    names_it(&with(&ex, p, json!(over))),
                    "{f} = {over} above the schema's max not refused: {ex}"
                );
                checked += 1;
            }
            if let Some(min) = s["minimum"].as_f64() {
                assert!(
                    !names_it(&moved(&ex, p, min)),
                    "{f} = min {min} refused: {ex}"
                );
                let under = min - min.abs().max(1.0) * 1e-9;
                assert!(
                    names_it(&with(&ex, p, json!(under))),
                    "{f} = {under} below the schema's min not refused: {ex}"
                );
                checked += 1;
            }
            if let Some(min) = s["exclusiveMinimum"].as_f64() {
                assert!(
                    names_it(&with(&ex, p, json!(min))),
                    "{f} = exclusive min {min} not refused: {ex}"
                );
                // A rate just above 0 on a path makes a reference of 1e10 s,
                // seconds to build in a debug build: there only 0 is tried.
                let path = matches!(ex["kind"].as_str(), Some("line" | "waypoints"));
                if !(path && (f.ends_with("speed_m_s") || f.ends_with("accel_m_s2"))) {
                    let above = min + 1e-9;
                    assert!(
                        !names_it(&with(&ex, p, json!(above))),
                        "{f} = {above} refused: {ex}"
                    );
                }
                checked += 1;
            }
            if s["type"] == "number" || s["type"] == json!(["number", "null"]) {
                assert!(
                    s.get("maximum").is_some()
                        && (s.get("minimum").is_some() || s.get("exclusiveMinimum").is_some()),
                    "{f} has no bounds in the schema: {s}"
                );
            }
            if let Some(n) = s["minItems"].as_u64() {
                let items = ex.pointer(p).unwrap().as_array().unwrap();
                let fewer: Vec<Value> = items.iter().take(n as usize - 1).cloned().collect();
                assert!(
                    names_it(&with(&ex, p, Value::Array(fewer))),
                    "{f} with {} items not refused",
                    n - 1
                );
                checked += 1;
            }
            if let Some(n) = s["maxItems"].as_u64() {
                let items = ex.pointer(p).unwrap().as_array().unwrap();
                let more: Vec<Value> = items.iter().cycle().take(n as usize + 1).cloned().collect();
                assert!(
                    names_it(&with(&ex, p, Value::Array(more))),
                    "{f} with {} items not refused",
                    n + 1
                );
                checked += 1;
            }
        }
    }
    assert!(checked > 60, "only {checked} bounds checked");
}

#[test]
fn required_members_are_what_serde_needs() {
    let doc = Doc::load();
    for ex in examples() {
        let schema = doc.branch(doc.trajectory_schema(), &ex);
        let required: Vec<&str> = schema["required"]
            .as_array()
            .map(|r| r.iter().filter_map(Value::as_str).collect())
            .unwrap_or_default();
        assert!(required.contains(&"kind"), "{schema}");
        for k in ex.as_object().unwrap().keys() {
            let mut less = ex.clone();
            less.as_object_mut().unwrap().remove(k);
            let parses = serde_json::from_value::<TrajectorySpec>(less).is_ok();
            assert_eq!(parses, !required.contains(&k.as_str()), "{k} of {ex}");
        }
        assert_eq!(
            schema["additionalProperties"], false,
            "unknown members are refused: {schema}"
        );
    }
}

#[test]
fn what_the_api_sends_back_parses_as_the_schema_says() {
    // `GET /api/trajectory` sends the spec as serialised: the same members
    // (defaults left out), so it still fits its branch.
    let doc = Doc::load();
    for ex in examples() {
        let spec: TrajectorySpec = serde_json::from_value(ex.clone()).unwrap();
        let back = serde_json::to_value(&spec).unwrap();
        let mut out = Vec::new();
        leaves(&doc, doc.trajectory_schema(), &back, "", "", &mut out);
        assert!(!out.is_empty());
    }
}

//! The JSON form of a plan request and of its answer, used by `executor-rs plan`.
//!
//! Request (velocity and acceleration arrays are optional and default to zeros; `control_period`
//! is optional and defaults to 0.004 s; 1 to 14 DoFs, every array of the same length):
//!
//! ```json
//! {"start":  {"position": [0, 0], "velocity": [0, 0], "acceleration": [0, 0]},
//!  "target": {"position": [1, -0.5]},
//!  "limits": {"velocity": [1, 1], "acceleration": [4, 4], "jerk": [40, 40]},
//!  "control_period": 0.004}
//! ```
//!
//! Answer: `{"duration": s, "control_period": s, "dofs": n, "setpoints": [{"t": s, "position":
//! [..], "velocity": [..], "acceleration": [..]}, ..]}` with the setpoints of
//! [`Plan`](crate::planner::Plan).
//!
//! Python's `json.dumps` writes `NaN`, `Infinity` and `-Infinity` for non-finite floats, which
//! strict JSON parsers reject with a position but no field name. They are accepted here as
//! numbers so that the check that follows can name the field that holds them.

use serde::Serialize;
use serde_json::{Map, Value};

use crate::planner::{
    KinematicLimits, KinematicState, Plan, PlanError, PlanRequest, DEFAULT_CONTROL_PERIOD,
};

fn invalid(field: impl Into<String>, reason: impl Into<String>) -> PlanError {
    PlanError::InvalidInput {
        field: field.into(),
        reason: reason.into(),
    }
}

/// Turns the bare tokens `NaN`, `Infinity` and `-Infinity` outside strings into the strings
/// `"NaN"`, `"Infinity"`, `"-Infinity"`, which [`parse_request`] reads as numbers.
fn quote_non_finite(text: &str) -> String {
    let mut out = String::with_capacity(text.len() + 16);
    let mut in_string = false;
    let mut escaped = false;
    let mut rest = text;
    while let Some(c) = rest.chars().next() {
        if in_string {
            out.push(c);
            if escaped {
                escaped = false;
            } else if c == '\\' {
                escaped = true;
            } else if c == '"' {
                in_string = false;
            }
            rest = &rest[c.len_utf8()..];
            continue;
        }
        if c == '"' {
            in_string = true;
        }
        let token = ["-Infinity", "Infinity", "NaN"]
            .into_iter()
            .find(|t| rest.starts_with(t));
        if let Some(token) = token {
            out.push('"');
            out.push_str(token);
            out.push('"');
            rest = &rest[token.len()..];
        } else {
            out.push(c);
            rest = &rest[c.len_utf8()..];
        }
    }
    out
}

fn object<'a>(value: &'a Value, field: &str) -> Result<&'a Map<String, Value>, PlanError> {
    value
        .as_object()
        .ok_or_else(|| invalid(field, format!("must be an object, got {}", kind(value))))
}

fn kind(value: &Value) -> &'static str {
    match value {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "an array",
        Value::Object(_) => "an object",
    }
}

fn only_keys(map: &Map<String, Value>, field: &str, allowed: &[&str]) -> Result<(), PlanError> {
    match map.keys().find(|k| !allowed.contains(&k.as_str())) {
        Some(key) => Err(invalid(
            if field.is_empty() {
                key.clone()
            } else {
                format!("{field}.{key}")
            },
            format!("unknown field (expected one of: {})", allowed.join(", ")),
        )),
        None => Ok(()),
    }
}

fn number(value: &Value, field: &str) -> Result<f64, PlanError> {
    match value {
        Value::Number(n) => n
            .as_f64()
            .ok_or_else(|| invalid(field, "is not representable as a double")),
        Value::String(s) if s == "NaN" => Ok(f64::NAN),
        Value::String(s) if s == "Infinity" => Ok(f64::INFINITY),
        Value::String(s) if s == "-Infinity" => Ok(f64::NEG_INFINITY),
        other => Err(invalid(
            field,
            format!("must be a number, got {}", kind(other)),
        )),
    }
}

fn numbers(
    map: &Map<String, Value>,
    parent: &str,
    key: &str,
) -> Result<Option<Vec<f64>>, PlanError> {
    let field = format!("{parent}.{key}");
    match map.get(key) {
        None | Some(Value::Null) => Ok(None),
        Some(Value::Array(items)) => items
            .iter()
            .enumerate()
            .map(|(i, v)| number(v, &format!("{field}[{i}]")))
            .collect::<Result<Vec<_>, _>>()
            .map(Some),
        Some(other) => Err(invalid(
            field,
            format!("must be an array of numbers, got {}", kind(other)),
        )),
    }
}

fn required(map: &Map<String, Value>, parent: &str, key: &str) -> Result<Vec<f64>, PlanError> {
    numbers(map, parent, key)?.ok_or_else(|| invalid(format!("{parent}.{key}"), "is missing"))
}

fn state(root: &Map<String, Value>, name: &str) -> Result<KinematicState, PlanError> {
    let value = root.get(name).ok_or_else(|| invalid(name, "is missing"))?;
    let map = object(value, name)?;
    only_keys(map, name, &["position", "velocity", "acceleration"])?;
    let position = required(map, name, "position")?;
    let n = position.len();
    Ok(KinematicState {
        velocity: numbers(map, name, "velocity")?.unwrap_or_else(|| vec![0.0; n]),
        acceleration: numbers(map, name, "acceleration")?.unwrap_or_else(|| vec![0.0; n]),
        position,
    })
}

/// Parses a plan request (see the module docs). Errors name the field, e.g.
/// `limits.jerk: is missing` or `start.position[1]: must be a number, got a string`.
/// Only the structure is checked here; [`crate::planner::plan`] checks the values.
pub fn parse_request(text: &str) -> Result<PlanRequest, PlanError> {
    let value: Value = serde_json::from_str(&quote_non_finite(text))
        .map_err(|e| invalid("request", format!("is not valid JSON: {e}")))?;
    let root = object(&value, "request")?;
    only_keys(root, "", &["start", "target", "limits", "control_period"])?;
    let start = state(root, "start")?;
    let target = state(root, "target")?;
    let limits_value = root
        .get("limits")
        .ok_or_else(|| invalid("limits", "is missing"))?;
    let limits_map = object(limits_value, "limits")?;
    only_keys(limits_map, "limits", &["velocity", "acceleration", "jerk"])?;
    let limits = KinematicLimits {
        velocity: required(limits_map, "limits", "velocity")?,
        acceleration: required(limits_map, "limits", "acceleration")?,
        jerk: required(limits_map, "limits", "jerk")?,
    };
    let control_period = match root.get("control_period") {
        None | Some(Value::Null) => DEFAULT_CONTROL_PERIOD,
        Some(v) => number(v, "control_period")?,
    };
    Ok(PlanRequest {
        start,
        target,
        limits,
        control_period,
    })
}

#[derive(Serialize)]
struct SetpointJson<'a> {
    t: f64,
    position: &'a [f64],
    velocity: &'a [f64],
    acceleration: &'a [f64],
}

#[derive(Serialize)]
struct PlanJson<'a> {
    duration: f64,
    control_period: f64,
    dofs: usize,
    setpoints: Vec<SetpointJson<'a>>,
}

/// Writes `plan` as the JSON answer (one line) to `out`.
pub fn write_plan(plan: &Plan, out: impl std::io::Write) -> serde_json::Result<()> {
    let json = PlanJson {
        duration: plan.duration,
        control_period: plan.control_period,
        dofs: plan.dofs(),
        setpoints: plan
            .setpoints
            .iter()
            .map(|s| SetpointJson {
                t: s.t,
                position: &s.position,
                velocity: &s.velocity,
                acceleration: &s.acceleration,
            })
            .collect(),
    };
    serde_json::to_writer(out, &json)
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"{"start": {"position": [0, 0]}, "target": {"position": [1, -0.5]},
        "limits": {"velocity": [1, 1], "acceleration": [4, 4], "jerk": [40, 40]}}"#;

    #[test]
    fn defaults_fill_in() {
        let request = parse_request(GOOD).unwrap();
        assert_eq!(request.start.velocity, vec![0.0, 0.0]);
        assert_eq!(request.target.acceleration, vec![0.0, 0.0]);
        assert_eq!(request.control_period, DEFAULT_CONTROL_PERIOD);
    }

    #[test]
    fn python_nan_reaches_the_value_check() {
        let text = GOOD.replace("[1, -0.5]", "[NaN, -Infinity]");
        let request = parse_request(&text).unwrap();
        assert!(request.target.position[0].is_nan());
        let err = crate::planner::plan(&request).unwrap_err().to_string();
        assert!(err.starts_with("target.position[0]"), "{err}");
    }

    #[test]
    fn strings_are_left_alone() {
        assert_eq!(
            quote_non_finite(r#"{"a": "NaN \" NaN", "b": NaN}"#),
            r#"{"a": "NaN \" NaN", "b": "NaN"}"#
        );
    }

    #[test]
    fn errors_name_fields() {
        let cases = [
            (
                GOOD.replace(r#""jerk": [40, 40]"#, r#""snap": [1, 1]"#),
                "limits.snap",
            ),
            (GOOD.replace(r#", "jerk": [40, 40]"#, ""), "limits.jerk"),
            (GOOD.replace("[0, 0]", r#"[0, "x"]"#), "start.position[1]"),
            (
                GOOD.replace(r#""target": {"position": [1, -0.5]},"#, ""),
                "target",
            ),
            ("[1]".to_string(), "request"),
            ("{".to_string(), "request"),
        ];
        for (text, field) in cases {
            match parse_request(&text) {
                Err(PlanError::InvalidInput { field: f, .. }) => assert_eq!(f, field, "{text}"),
                other => panic!("{text}: {other:?}"),
            }
        }
    }
}

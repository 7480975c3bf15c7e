//! The key registry (`proto/registry.json`) and the check the executor runs against it at start.
//!
//! The registry lists every key expression on the LTODO bus with its kind (publisher, queryable or
//! liveliness), its message types and the one service that produces it. The executor declares in
//! code which keys it uses ([`executor_declarations`]); [`check`] compares the two and the node
//! refuses to start on any mismatch, so a schema change cannot silently split the system.
//!
//! Keys may contain the placeholders `{service}` and `{instance}`; declarations are compared on
//! the template, and [`resolve_key`] fills them in per process.

use std::fmt;

use prost::Name;
use serde::Deserialize;
use sha2::{Digest, Sha256};

use crate::msgs;

/// The registry as it was when the crate was compiled (the default when no path is configured).
pub const EMBEDDED_REGISTRY: &str = include_str!("../../proto/registry.json");

/// Name under which the executor produces its keys in the registry.
pub const EXECUTOR_SERVICE: &str = "executor";

/// Producer value meaning "every service produces this key" (status, liveliness).
pub const ANY_PRODUCER: &str = "*";

/// What a key expression is used for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Kind {
    /// Samples published on the key, one message type.
    Publisher,
    /// A queryable answering requests of one type with replies of another.
    Queryable,
    /// A liveliness token; carries no payload.
    Liveliness,
    /// Only in a declaration: the executor subscribes to a key another service publishes (the
    /// registry lists that key as a publisher of its producer, so this never comes from the file).
    #[serde(skip)]
    Subscriber,
}

impl fmt::Display for Kind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Kind::Publisher => "publisher",
            Kind::Queryable => "queryable",
            Kind::Liveliness => "liveliness",
            Kind::Subscriber => "subscriber",
        })
    }
}

/// One entry of the registry file.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
pub struct Entry {
    /// Key expression, possibly with `{service}` / `{instance}` placeholders.
    pub key: String,
    /// Publisher, queryable or liveliness.
    pub kind: Kind,
    /// Service that produces the key, or `*` for every service.
    pub producer: String,
    /// Full protobuf name of a publisher's message, e.g. `ltodo_msgs.JointSetpoint`.
    #[serde(default)]
    pub message: Option<String>,
    /// Full protobuf name of a queryable's request.
    #[serde(default)]
    pub request: Option<String>,
    /// Full protobuf name of a queryable's reply.
    #[serde(default)]
    pub reply: Option<String>,
    /// Human description.
    #[serde(default)]
    pub doc: Option<String>,
    /// A control-rate publication: its producer also publishes it in batches on
    /// [`KEY_STREAM`] (see [`crate::batch`]).
    #[serde(default)]
    pub batched: bool,
}

/// The whole registry file.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
pub struct Registry {
    /// Format version of the file.
    pub version: u32,
    /// Human description.
    #[serde(default)]
    pub description: Option<String>,
    /// Every key expression on the bus.
    pub entries: Vec<Entry>,
}

/// A registry together with where it came from and its digest.
#[derive(Debug, Clone)]
pub struct LoadedRegistry {
    /// The parsed registry.
    pub registry: Registry,
    /// Lowercase hex SHA-256 of the file's bytes, reported in `ServiceStatus.registry_digest` so
    /// that one can tell which registry each service checked.
    pub digest: String,
    /// `embedded` or the file path.
    pub source: String,
}

/// Why the registry could not be loaded or does not match the executor's declarations.
#[derive(Debug, thiserror::Error)]
pub enum RegistryError {
    /// The file could not be read.
    #[error("cannot read registry {path}: {source}")]
    Read {
        /// Path that was tried.
        path: String,
        /// Underlying I/O error.
        source: std::io::Error,
    },
    /// The file is not a valid registry.
    #[error("registry {path} is not valid: {source}")]
    Parse {
        /// `embedded` or the path.
        path: String,
        /// JSON error.
        source: serde_json::Error,
    },
    /// One or more declarations disagree with the registry.
    #[error("registry {source_name} does not match the executor's declarations:\n  - {}", .problems.join("\n  - "))]
    Mismatch {
        /// `embedded` or the path.
        source_name: String,
        /// One line per problem.
        problems: Vec<String>,
    },
}

/// Lowercase hex SHA-256 of `bytes`.
pub fn digest(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// Parses registry JSON text; `source` names it in errors.
pub fn parse(text: &str, source: &str) -> Result<LoadedRegistry, RegistryError> {
    let registry = serde_json::from_str(text).map_err(|e| RegistryError::Parse {
        path: source.to_string(),
        source: e,
    })?;
    Ok(LoadedRegistry {
        registry,
        digest: digest(text.as_bytes()),
        source: source.to_string(),
    })
}

/// Loads the registry from `path`, or the embedded copy when `path` is `None`.
pub fn load(path: Option<&std::path::Path>) -> Result<LoadedRegistry, RegistryError> {
    match path {
        None => parse(EMBEDDED_REGISTRY, "embedded"),
        Some(path) => {
            let shown = path.display().to_string();
            let text = std::fs::read_to_string(path).map_err(|e| RegistryError::Read {
                path: shown.clone(),
                source: e,
            })?;
            parse(&text, &shown)
        }
    }
}

/// Message types of a declared key.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Types {
    /// A publisher's message type.
    Message(String),
    /// A queryable's request and reply types.
    Query {
        /// Request type.
        request: String,
        /// Reply type.
        reply: String,
    },
    /// A liveliness token (no payload).
    None,
}

/// One key the executor uses, as it declares it in code.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Declaration {
    /// Key template exactly as in the registry (placeholders included).
    pub key: String,
    /// What the executor does with the key.
    pub kind: Kind,
    /// Message types it puts on the key.
    pub types: Types,
}

impl Declaration {
    /// A publisher of message `M`.
    pub fn publisher<M: Name>(key: &str) -> Self {
        Self {
            key: key.into(),
            kind: Kind::Publisher,
            types: Types::Message(M::full_name()),
        }
    }

    /// A queryable answering `Req` with `Rep`.
    pub fn queryable<Req: Name, Rep: Name>(key: &str) -> Self {
        Self {
            key: key.into(),
            kind: Kind::Queryable,
            types: Types::Query {
                request: Req::full_name(),
                reply: Rep::full_name(),
            },
        }
    }

    /// A subscription to message `M`, which another service publishes.
    pub fn subscriber<M: Name>(key: &str) -> Self {
        Self {
            key: key.into(),
            kind: Kind::Subscriber,
            types: Types::Message(M::full_name()),
        }
    }

    /// A liveliness token.
    pub fn liveliness(key: &str) -> Self {
        Self {
            key: key.into(),
            kind: Kind::Liveliness,
            types: Types::None,
        }
    }
}

/// Key template of the motion command queryable.
pub const KEY_COMMAND: &str = "ltodo/executor/command";
/// Key of the setpoint stream.
pub const KEY_SETPOINT: &str = "ltodo/executor/setpoint";
/// Key of motion results.
pub const KEY_RESULT: &str = "ltodo/executor/result";
/// Key of the commanded robot state.
pub const KEY_STATE: &str = "ltodo/executor/state";
/// Key of gripper commands, in stream order with the setpoints.
pub const KEY_GRIPPER: &str = "ltodo/executor/gripper";
/// Key template of every service's status queryable.
pub const KEY_STATUS: &str = "ltodo/status/{service}/{instance}";
/// Key template of every process's liveliness token.
pub const KEY_ALIVE: &str = "ltodo/alive/{service}/{instance}";
/// Key template of the query tap: every answered command, published after its reply for recorders.
pub const KEY_TAP: &str = "ltodo/tap/{service}/{instance}";
/// Key template of a process's batched publications (keys marked `batched`), for recorders.
pub const KEY_STREAM: &str = "ltodo/stream/{service}/{instance}";
/// Key of the simulator's clock, the flow control of the lockstep pace (subscribed to only then).
pub const KEY_SIM_CLOCK: &str = "ltodo/sim/clock";

/// Key of the robot's measured state: the simulator publishes it, and a robot driver would
/// publish the same key; the executor starts from it and checks each motion's start against it
/// ([`crate::measured`]).
pub const KEY_ROBOT_STATE: &str = "ltodo/sim/robot_state";

/// Every key the executor declares, with kind and prost full type names (the clock subscription
/// too, though only the lockstep pace declares it: a registry that moved it breaks either pace's
/// build the same way, and is caught at start whatever the pace).
pub fn executor_declarations() -> Vec<Declaration> {
    vec![
        Declaration::queryable::<msgs::MotionCommand, msgs::CommandAck>(KEY_COMMAND),
        Declaration::publisher::<msgs::JointSetpoint>(KEY_SETPOINT),
        Declaration::publisher::<msgs::MotionResult>(KEY_RESULT),
        Declaration::publisher::<msgs::RobotState>(KEY_STATE),
        Declaration::publisher::<msgs::GripperCommand>(KEY_GRIPPER),
        Declaration::queryable::<msgs::StatusRequest, msgs::ServiceStatus>(KEY_STATUS),
        Declaration::liveliness(KEY_ALIVE),
        Declaration::publisher::<msgs::QueryExchange>(KEY_TAP),
        Declaration::publisher::<msgs::MessageBatch>(KEY_STREAM),
        Declaration::subscriber::<msgs::SimClock>(KEY_SIM_CLOCK),
        Declaration::subscriber::<msgs::RobotState>(KEY_ROBOT_STATE),
    ]
}

impl LoadedRegistry {
    /// Whether the registry marks `key` batched (its producer also publishes it on
    /// [`KEY_STREAM`]).
    pub fn is_batched(&self, key: &str) -> bool {
        self.registry
            .entries
            .iter()
            .any(|e| e.key == key && e.batched)
    }
}

/// Fills `{service}` and `{instance}` in a key template.
pub fn resolve_key(template: &str, service: &str, instance: &str) -> String {
    template
        .replace("{service}", service)
        .replace("{instance}", instance)
}

fn show(value: &Option<String>) -> String {
    value
        .as_deref()
        .map_or_else(|| "nothing".to_string(), |v| format!("`{v}`"))
}

/// Compares `declarations` of service `service` against `registry`.
///
/// Every declared key must be in the registry with the same kind, the same message types, and a
/// producer equal to `service` or `*`. All problems are collected, not only the first.
pub fn check(
    loaded: &LoadedRegistry,
    declarations: &[Declaration],
    service: &str,
) -> Result<(), RegistryError> {
    let mut problems = Vec::new();
    for decl in declarations {
        let matches: Vec<&Entry> = loaded
            .registry
            .entries
            .iter()
            .filter(|e| e.key == decl.key)
            .collect();
        let entry = match matches.as_slice() {
            [] => {
                problems.push(format!(
                    "`{}` ({}) is not in the registry",
                    decl.key, decl.kind
                ));
                continue;
            }
            [entry] => *entry,
            _ => {
                problems.push(format!(
                    "`{}` is listed {} times in the registry",
                    decl.key,
                    matches.len()
                ));
                continue;
            }
        };
        // A subscription reads what the registry lists as some other service's publisher.
        let (kind, produced_here) = match decl.kind {
            Kind::Subscriber => (Kind::Publisher, false),
            kind => (kind, true),
        };
        if entry.kind != kind {
            problems.push(format!(
                "`{}`: registry says kind {}, the executor declares a {}",
                decl.key, entry.kind, decl.kind
            ));
        }
        if produced_here && entry.producer != service && entry.producer != ANY_PRODUCER {
            problems.push(format!(
                "`{}`: registry names producer `{}`, not `{service}`",
                decl.key, entry.producer
            ));
        }
        let (message, request, reply) = match &decl.types {
            Types::Message(m) => (Some(m.clone()), None, None),
            Types::Query { request, reply } => (None, Some(request.clone()), Some(reply.clone())),
            Types::None => (None, None, None),
        };
        for (field, registered, declared) in [
            ("message", &entry.message, &message),
            ("request", &entry.request, &request),
            ("reply", &entry.reply, &reply),
        ] {
            if registered != declared {
                problems.push(format!(
                    "`{}`: registry lists {field} {}, the executor uses {}",
                    decl.key,
                    show(registered),
                    show(declared)
                ));
            }
        }
    }
    if problems.is_empty() {
        Ok(())
    } else {
        Err(RegistryError::Mismatch {
            source_name: loaded.source.clone(),
            problems,
        })
    }
}

/// Keys the registry assigns to `service` itself (not `*`) that `declarations` do not cover:
/// keys this build does not serve yet. Not an error (a newer registry may list keys for a
/// feature still to come), but worth a warning at start.
pub fn undeclared(
    loaded: &LoadedRegistry,
    declarations: &[Declaration],
    service: &str,
) -> Vec<String> {
    loaded
        .registry
        .entries
        .iter()
        .filter(|e| e.producer == service && !declarations.iter().any(|d| d.key == e.key))
        .map(|e| e.key.clone())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn embedded_json() -> serde_json::Value {
        serde_json::from_str(EMBEDDED_REGISTRY).unwrap()
    }

    fn check_json(value: &serde_json::Value) -> Result<(), RegistryError> {
        let loaded = parse(&value.to_string(), "test").unwrap();
        check(&loaded, &executor_declarations(), EXECUTOR_SERVICE)
    }

    fn edit_entry(key: &str, edit: impl FnOnce(&mut serde_json::Value)) -> serde_json::Value {
        let mut value = embedded_json();
        let entry = value["entries"]
            .as_array_mut()
            .unwrap()
            .iter_mut()
            .find(|e| e["key"] == key)
            .unwrap();
        edit(entry);
        value
    }

    fn problems(result: Result<(), RegistryError>) -> Vec<String> {
        match result {
            Err(RegistryError::Mismatch { problems, .. }) => problems,
            other => panic!("expected a mismatch, got {other:?}"),
        }
    }

    #[test]
    fn accepts_the_real_registry() {
        let loaded = load(None).unwrap();
        check(&loaded, &executor_declarations(), EXECUTOR_SERVICE).unwrap();
        assert_eq!(loaded.digest.len(), 64);
        assert!(loaded
            .digest
            .chars()
            .all(|c| c.is_ascii_hexdigit() && !c.is_ascii_uppercase()));
    }

    #[test]
    fn rejects_a_missing_key() {
        let mut value = embedded_json();
        value["entries"]
            .as_array_mut()
            .unwrap()
            .retain(|e| e["key"] != KEY_SETPOINT);
        let p = problems(check_json(&value));
        assert_eq!(p.len(), 1);
        assert!(p[0].contains("ltodo/executor/setpoint") && p[0].contains("not in the registry"));
    }

    #[test]
    fn rejects_a_different_kind() {
        let value = edit_entry(KEY_RESULT, |e| e["kind"] = "queryable".into());
        let p = problems(check_json(&value));
        assert!(p.iter().any(|l| l.contains("kind queryable")), "{p:?}");
    }

    #[test]
    fn rejects_a_different_message_type() {
        let value = edit_entry(KEY_SETPOINT, |e| {
            e["message"] = "ltodo_msgs.RobotState".into()
        });
        let p = problems(check_json(&value));
        assert!(p[0].contains("ltodo_msgs.RobotState"), "{p:?}");
    }

    #[test]
    fn rejects_a_different_reply_type() {
        let value = edit_entry(KEY_COMMAND, |e| {
            e["reply"] = "ltodo_msgs.MotionResult".into()
        });
        let p = problems(check_json(&value));
        assert!(p[0].contains("reply"), "{p:?}");
    }

    #[test]
    fn rejects_another_producer() {
        let value = edit_entry(KEY_STATE, |e| e["producer"] = "simulator".into());
        let p = problems(check_json(&value));
        assert!(p[0].contains("producer `simulator`"), "{p:?}");
    }

    #[test]
    fn the_clock_subscription_needs_a_sim_clock_publisher_of_any_producer() {
        // The real registry names the simulator as producer: accepted (accepts_the_real_registry).
        let value = edit_entry(KEY_SIM_CLOCK, |e| {
            e["message"] = "ltodo_msgs.StepReply".into()
        });
        let p = problems(check_json(&value));
        assert!(
            p.len() == 1 && p[0].contains("ltodo_msgs.StepReply"),
            "{p:?}"
        );
        let value = edit_entry(KEY_SIM_CLOCK, |e| e["kind"] = "queryable".into());
        let p = problems(check_json(&value));
        assert!(
            p.iter()
                .any(|l| l.contains("kind queryable") && l.contains("subscriber")),
            "{p:?}"
        );
    }

    #[test]
    fn rejects_a_duplicate_key() {
        let mut value = embedded_json();
        let entries = value["entries"].as_array_mut().unwrap();
        let copy = entries
            .iter()
            .find(|e| e["key"] == KEY_STATE)
            .unwrap()
            .clone();
        entries.push(copy);
        let p = problems(check_json(&value));
        assert!(p[0].contains("2 times"), "{p:?}");
    }

    #[test]
    fn collects_every_problem() {
        let mut value = edit_entry(KEY_STATE, |e| e["producer"] = "simulator".into());
        value["entries"]
            .as_array_mut()
            .unwrap()
            .retain(|e| e["key"] != KEY_ALIVE);
        assert_eq!(problems(check_json(&value)).len(), 2);
    }

    #[test]
    fn lists_executor_keys_this_build_does_not_declare() {
        let mut value = embedded_json();
        value["entries"]
            .as_array_mut()
            .unwrap()
            .push(serde_json::json!(
                {"key": "ltodo/executor/future", "kind": "publisher", "producer": "executor",
                 "message": "ltodo_msgs.Header"}
            ));
        let loaded = parse(&value.to_string(), "test").unwrap();
        let keys = undeclared(&loaded, &executor_declarations(), EXECUTOR_SERVICE);
        assert!(
            keys.contains(&"ltodo/executor/future".to_string()),
            "{keys:?}"
        );
        assert!(!keys.contains(&KEY_SETPOINT.to_string()));
    }

    #[test]
    fn invalid_json_is_a_parse_error() {
        assert!(matches!(parse("{", "x"), Err(RegistryError::Parse { .. })));
    }

    #[test]
    fn digest_is_sha256_hex() {
        assert_eq!(
            digest(b"abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }

    #[test]
    fn resolves_placeholders() {
        assert_eq!(
            resolve_key(KEY_STATUS, "executor", "executor-42"),
            "ltodo/status/executor/executor-42"
        );
    }
}

//! Decode/re-encode of protobuf test vectors, to prove Rust and Python agree byte for byte.
//!
//! `executor-rs codec --in DIR --out DIR` reads every `DIR/<full.Name>.bin` (for example
//! `ltodo_msgs.JointSetpoint.bin`), decodes it as that message type, re-encodes it and writes
//! `OUT/<full.Name>.bin`. The Python side can then compare both directories.
//!
//! The table of types is one macro invocation ([`MESSAGE_NAMES`] and [`roundtrip`] come from the
//! same list), and a unit test checks it against the embedded FileDescriptorSet, so a message
//! added to the schema cannot be forgotten here.

use std::path::{Path, PathBuf};

use prost::{Message, Name};

use crate::msgs;

/// Why a vector could not be round-tripped.
#[derive(Debug, thiserror::Error)]
pub enum CodecError {
    /// The file name names no known message type.
    #[error("{path}: unknown message type `{name}` (expected a full name such as ltodo_msgs.JointSetpoint)")]
    UnknownType {
        /// The file.
        path: String,
        /// Type name taken from the file name.
        name: String,
    },
    /// The bytes do not decode as the named type.
    #[error("{path}: does not decode as {name}: {source}")]
    Decode {
        /// The file.
        path: String,
        /// Type name.
        name: String,
        /// prost's error.
        source: prost::DecodeError,
    },
    /// Reading or writing failed.
    #[error("{path}: {source}")]
    Io {
        /// The file or directory.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
}

macro_rules! message_table {
    ($($ty:ident),* $(,)?) => {
        /// Rust type names of every message the codec knows, in schema order.
        pub const MESSAGE_NAMES: &[&str] = &[$(stringify!($ty)),*];

        /// Full protobuf names (`ltodo_msgs.X`) of every message the codec knows.
        pub fn full_names() -> Vec<String> {
            vec![$(<msgs::$ty as Name>::full_name()),*]
        }

        /// Decodes `bytes` as the message named `full_name` and re-encodes it; `None` for an
        /// unknown name.
        pub fn roundtrip(full_name: &str, bytes: &[u8]) -> Option<Result<Vec<u8>, prost::DecodeError>> {
            $(
                if full_name == <msgs::$ty as Name>::full_name() {
                    return Some(msgs::$ty::decode(bytes).map(|m| m.encode_to_vec()));
                }
            )*
            None
        }
    };
}

message_table!(
    // common.proto
    Header,
    Vector2,
    Vector3,
    Quaternion,
    Pose,
    Error,
    KeyValue,
    // camera.proto
    CameraModel,
    Image,
    Frame,
    CaptureRequest,
    CaptureReply,
    // health.proto
    StatusRequest,
    ServiceStatus,
    // motion.proto
    JointVector,
    JointMove,
    GraspTarget,
    PinchGrasp,
    CageGrasp,
    CagePinchDilation,
    EndpointSeparation,
    ExposureMove,
    Perturbation,
    PickPlace,
    Home,
    Cancel,
    EStop,
    MotionCommand,
    CommandAck,
    JointSetpoint,
    MotionResult,
    GripperState,
    RobotState,
    GripperCommand,
    // policy.proto
    EpisodeRequest,
    EpisodeStatus,
    PolicyDecision,
    // recorder.proto
    RecordingStatus,
    QueryExchange,
    MessageBatch,
    BatchedMessage,
    // sim.proto
    ScenarioRequest,
    ScenarioReply,
    SimClock,
    StepRequest,
    StepReply,
    CableTruth,
    CrossingTruth,
    GroundTruth,
    GroundTruthRequest,
    GroundTruthReply,
    SceneHealth,
    // topology.proto
    Crossing,
    KnotRange,
    GraspPoint,
    TopologyRequest,
    TopologyReply,
    // trace.proto
    TracePoint,
    Trace,
    TraceRequest,
    TraceReply,
);

/// The message type a vector file is named after: `ltodo_msgs.JointSetpoint.bin` ->
/// `ltodo_msgs.JointSetpoint`. `None` for files not ending in `.bin`.
pub fn type_of_file(path: &Path) -> Option<String> {
    let name = path.file_name()?.to_str()?;
    name.strip_suffix(".bin").map(str::to_string)
}

/// Round-trips one vector file, returning the type name and the re-encoded bytes.
pub fn roundtrip_file(path: &Path) -> Result<(String, Vec<u8>), CodecError> {
    let shown = path.display().to_string();
    let name = type_of_file(path).ok_or_else(|| CodecError::UnknownType {
        path: shown.clone(),
        name: String::new(),
    })?;
    let bytes = std::fs::read(path).map_err(|source| CodecError::Io {
        path: shown.clone(),
        source,
    })?;
    match roundtrip(&name, &bytes) {
        None => Err(CodecError::UnknownType { path: shown, name }),
        Some(Err(source)) => Err(CodecError::Decode {
            path: shown,
            name,
            source,
        }),
        Some(Ok(encoded)) => Ok((name, encoded)),
    }
}

/// The `.bin` files of `dir`, sorted by name.
pub fn vector_files(dir: &Path) -> Result<Vec<PathBuf>, CodecError> {
    let io = |source| CodecError::Io {
        path: dir.display().to_string(),
        source,
    };
    let mut files = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(io)? {
        let path = entry.map_err(io)?.path();
        if path.is_file() && type_of_file(&path).is_some() {
            files.push(path);
        }
    }
    files.sort();
    Ok(files)
}

/// Round-trips every `.bin` file of `input` into `output` (created if missing); returns how many
/// files were written. Stops at the first error.
pub fn roundtrip_dir(input: &Path, output: &Path) -> Result<usize, CodecError> {
    let files = vector_files(input)?;
    std::fs::create_dir_all(output).map_err(|source| CodecError::Io {
        path: output.display().to_string(),
        source,
    })?;
    for path in &files {
        let (name, encoded) = roundtrip_file(path)?;
        let target = output.join(format!("{name}.bin"));
        std::fs::write(&target, encoded).map_err(|source| CodecError::Io {
            path: target.display().to_string(),
            source,
        })?;
    }
    Ok(files.len())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_covers_every_message_in_the_descriptor_set() {
        let mut table = full_names();
        table.sort();
        let schema = msgs::descriptor_message_names();
        let missing: Vec<_> = schema.iter().filter(|n| !table.contains(n)).collect();
        let extra: Vec<_> = table.iter().filter(|n| !schema.contains(n)).collect();
        assert!(missing.is_empty(), "add to message_table!: {missing:?}");
        assert!(extra.is_empty(), "not in the schema: {extra:?}");
        assert_eq!(table.len(), MESSAGE_NAMES.len());
    }

    #[test]
    fn unknown_type_is_an_error() {
        assert!(roundtrip("ltodo_msgs.Nope", &[]).is_none());
    }

    #[test]
    fn roundtrip_of_an_encoded_message_is_identical() {
        let message = msgs::JointSetpoint {
            command_id: 7,
            index: 3,
            time_from_start: 0.016,
            left_position: Some(msgs::JointVector {
                values: vec![0.1, -0.2, 0.3],
            }),
            last: true,
            ..Default::default()
        };
        let bytes = message.encode_to_vec();
        let again = roundtrip("ltodo_msgs.JointSetpoint", &bytes)
            .unwrap()
            .unwrap();
        assert_eq!(bytes, again);
    }

    #[test]
    fn file_names_give_types() {
        assert_eq!(
            type_of_file(Path::new("x/ltodo_msgs.JointSetpoint.bin")).as_deref(),
            Some("ltodo_msgs.JointSetpoint")
        );
        assert_eq!(type_of_file(Path::new("x/README.md")), None);
    }
}

//! Cross-language vectors: every committed `tests/vectors/<full.Name>.bin` (written by the Python
//! side) decodes and re-encodes byte for byte, and every message type of the schema has one.

use std::path::{Path, PathBuf};
use std::process::Command;

use executor_rs::{codec, msgs};

fn vectors_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/vectors")
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("executor-rs-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn every_vector_roundtrips_byte_identically() {
    let files = codec::vector_files(&vectors_dir()).expect("tests/vectors exists");
    assert!(!files.is_empty());
    for path in files {
        let original = std::fs::read(&path).unwrap();
        let (name, encoded) = codec::roundtrip_file(&path).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(encoded, original, "{name} re-encodes differently");
    }
}

#[test]
fn every_message_type_has_a_vector() {
    let dir = vectors_dir();
    let missing: Vec<String> = msgs::descriptor_message_names()
        .into_iter()
        .filter(|name| !dir.join(format!("{name}.bin")).is_file())
        .collect();
    assert!(
        missing.is_empty(),
        "no vector in tests/vectors for {missing:?}"
    );
}

#[test]
fn codec_command_writes_identical_files() {
    let out = scratch("codec-out");
    let status = Command::new(env!("CARGO_BIN_EXE_executor-rs"))
        .args(["codec", "--in"])
        .arg(vectors_dir())
        .arg("--out")
        .arg(&out)
        .status()
        .unwrap();
    assert!(status.success());
    for path in codec::vector_files(&vectors_dir()).unwrap() {
        let written = std::fs::read(out.join(path.file_name().unwrap())).unwrap();
        assert_eq!(written, std::fs::read(&path).unwrap(), "{}", path.display());
    }
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn codec_command_rejects_an_unknown_type() {
    let input = scratch("codec-unknown");
    std::fs::write(input.join("ltodo_msgs.NoSuchMessage.bin"), [8u8, 1]).unwrap();
    let output = Command::new(env!("CARGO_BIN_EXE_executor-rs"))
        .args(["codec", "--in"])
        .arg(&input)
        .arg("--out")
        .arg(input.join("out"))
        .output()
        .unwrap();
    assert_eq!(output.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("unknown message type `ltodo_msgs.NoSuchMessage`"),
        "{stderr}"
    );
    let _ = std::fs::remove_dir_all(&input);
}

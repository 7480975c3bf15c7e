//! Compiles the LTODO protobuf schemas (`../proto/ltodo_msgs/*.proto`) into Rust with prost.
//!
//! `protox` is a pure-Rust protobuf compiler, so no system `protoc` is needed. Besides the
//! generated code, the FileDescriptorSet is written to `OUT_DIR/ltodo_msgs.fds.bin`, so the crate
//! can embed it and tests can enumerate every message type of the schema.

use std::path::{Path, PathBuf};

use prost::Message;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let manifest_dir = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR")?);
    let proto_root = manifest_dir.join("../proto");
    let schema_dir = proto_root.join("ltodo_msgs");
    println!("cargo:rerun-if-changed={}", schema_dir.display());
    println!(
        "cargo:rerun-if-changed={}",
        proto_root.join("registry.json").display()
    );

    let mut files: Vec<PathBuf> = std::fs::read_dir(&schema_dir)?
        .filter_map(|entry| entry.ok().map(|e| e.path()))
        .filter(|path| path.extension().is_some_and(|ext| ext == "proto"))
        .collect();
    files.sort();
    for file in &files {
        println!("cargo:rerun-if-changed={}", file.display());
    }
    // protox resolves imports ("ltodo_msgs/common.proto") against the include root, so the
    // files are named relative to it as well.
    let relative: Vec<&Path> = files
        .iter()
        .map(|path| {
            path.strip_prefix(&proto_root)
                .expect("proto file under the include root")
        })
        .collect();

    let fds = protox::compile(&relative, [&proto_root])?;
    let out_dir = PathBuf::from(std::env::var("OUT_DIR")?);
    std::fs::write(out_dir.join("ltodo_msgs.fds.bin"), fds.encode_to_vec())?;

    prost_build::Config::new()
        .enable_type_names()
        .compile_fds(fds)?;
    Ok(())
}

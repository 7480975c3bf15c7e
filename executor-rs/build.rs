//! Compiles the LTODO protobuf schemas (`../proto/ltodo_msgs/*.proto`) into Rust with prost, and
//! writes the YuMi's joint limits and home pose from `../assets/yumi/yumi_limits.json` (the one
//! source Python reads too) as Rust constants into `OUT_DIR/yumi_limits.rs` for `src/limits.rs`.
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

    let limits = manifest_dir.join("../assets/yumi/yumi_limits.json");
    println!("cargo:rerun-if-changed={}", limits.display());
    std::fs::write(
        out_dir.join("yumi_limits.rs"),
        yumi_limits(&std::fs::read_to_string(&limits)?)?,
    )?;
    Ok(())
}

/// The constants `src/limits.rs` includes, from the text of `yumi_limits.json`. Floats are
/// written with `{:?}`, which prints the shortest text that reads back as the same `f64`.
fn yumi_limits(json: &str) -> Result<String, Box<dyn std::error::Error>> {
    let data: serde_json::Value = serde_json::from_str(json)?;
    let num = |v: &serde_json::Value, what: &str| {
        v.as_f64()
            .ok_or_else(|| format!("yumi_limits.json: {what} is not a number"))
    };
    let joints = data["joints"]
        .as_array()
        .ok_or("yumi_limits.json: no \"joints\" list")?;
    let mut table = String::new();
    let mut abb = String::new();
    for (i, j) in joints.iter().enumerate() {
        let field = |key: &str| num(&j[key], &format!("joints[{i}].{key}"));
        table += &format!(
            "    ({:?}, {:?}, {:?}),\n",
            field("lower_deg")?,
            field("upper_deg")?,
            field("max_speed_deg_s")?
        );
        abb += &format!("{}, ", j["abb"].as_u64().ok_or("joints[].abb")?);
    }
    let home = |arm: &str| -> Result<String, Box<dyn std::error::Error>> {
        let values = data["home_deg"][arm]
            .as_array()
            .ok_or_else(|| format!("yumi_limits.json: no home_deg.{arm}"))?;
        let v: Result<Vec<String>, _> = values
            .iter()
            .map(|v| num(v, &format!("home_deg.{arm}[]")).map(|x| format!("{x:?}")))
            .collect();
        Ok(v?.join(", "))
    };
    let n = joints.len();
    Ok(format!(
        "// Written by build.rs from assets/yumi/yumi_limits.json; edit that file instead.\n\
         const JOINTS_IN_SOURCE: usize = {n};\n\
         /// (lower, upper, max speed) per chain index, degrees and degrees per second.\n\
         const LIMITS_DEG: [(f64, f64, f64); {n}] = [\n{table}];\n\
         const ABB_JOINTS_IN_SOURCE: [u8; {n}] = [{abb}];\n\
         const ACCELERATION_PER_VELOCITY_IN_SOURCE: f64 = {:?};\n\
         const JERK_PER_ACCELERATION_IN_SOURCE: f64 = {:?};\n\
         const LEFT_HOME_DEG: [f64; {n}] = [{}];\n\
         const RIGHT_HOME_DEG: [f64; {n}] = [{}];\n",
        num(
            &data["acceleration_per_velocity"],
            "acceleration_per_velocity"
        )?,
        num(&data["jerk_per_acceleration"], "jerk_per_acceleration")?,
        home("left")?,
        home("right")?,
    ))
}

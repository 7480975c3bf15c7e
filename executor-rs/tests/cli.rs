//! The built binary: `plan` answers and refuses bad requests (exit 2, one clear line on stderr,
//! nothing on stdout); `run` refuses a mismatching registry (exit 3) and bad configuration
//! (exit 2) before touching the network.

use std::path::PathBuf;
use std::process::{Command, Output};

const GOOD: &str = r#"{"start": {"position": [0.0, 0.5, -0.2]},
  "target": {"position": [1.0, -0.5, 0.3], "velocity": [0, 0, 0]},
  "limits": {"velocity": [1, 2, 1], "acceleration": [4, 4, 4], "jerk": [40, 40, 40]},
  "control_period": 0.004}"#;

fn scratch_file(name: &str, text: &str) -> PathBuf {
    let path = std::env::temp_dir().join(format!("executor-rs-{}-{name}", std::process::id()));
    std::fs::write(&path, text).unwrap();
    path
}

fn plan(name: &str, request: &str) -> Output {
    let path = scratch_file(name, request);
    let output = Command::new(env!("CARGO_BIN_EXE_executor-rs"))
        .args(["plan", "--request"])
        .arg(&path)
        .output()
        .unwrap();
    let _ = std::fs::remove_file(path);
    output
}

#[test]
fn plan_prints_the_sampled_trajectory() {
    let output = plan("good.json", GOOD);
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let json: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
    assert_eq!(json["dofs"], 3);
    assert_eq!(json["control_period"], 0.004);
    let duration = json["duration"].as_f64().unwrap();
    let setpoints = json["setpoints"].as_array().unwrap();
    assert_eq!(setpoints.len(), (duration / 0.004 - 1e-9).ceil() as usize);
    assert_eq!(setpoints[0]["t"], 0.004);
    let last = setpoints.last().unwrap();
    assert_eq!(last["t"].as_f64().unwrap(), duration);
    assert_eq!(last["position"], serde_json::json!([1.0, -0.5, 0.3]));
    assert_eq!(last["velocity"], serde_json::json!([0.0, 0.0, 0.0]));
    for s in setpoints {
        assert_eq!(s["position"].as_array().unwrap().len(), 3);
        assert_eq!(s["acceleration"].as_array().unwrap().len(), 3);
    }
}

#[test]
fn plan_reads_stdin() {
    use std::io::Write;
    let mut child = Command::new(env!("CARGO_BIN_EXE_executor-rs"))
        .args(["plan", "--request", "-"])
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    child
        .stdin
        .take()
        .unwrap()
        .write_all(GOOD.as_bytes())
        .unwrap();
    let output = child.wait_with_output().unwrap();
    assert!(output.status.success());
    assert!(!output.stdout.is_empty());
}

#[test]
fn bad_plan_requests_exit_2_naming_the_field() {
    let cases: Vec<(&str, String, &str)> = vec![
        ("nan", GOOD.replace("[1.0, -0.5, 0.3]", "[NaN, -0.5, 0.3]"), "target.position[0]"),
        ("inf", GOOD.replace(r#""jerk": [40, 40, 40]"#, r#""jerk": [40, Infinity, 40]"#), "limits.jerk[1]"),
        ("length", GOOD.replace("[0.0, 0.5, -0.2]", "[0.0, 0.5]"), "target.position"),
        ("velocity-length", GOOD.replace(r#""velocity": [0, 0, 0]"#, r#""velocity": [0, 0]"#), "target.velocity"),
        ("zero-limit", GOOD.replace(r#""velocity": [1, 2, 1]"#, r#""velocity": [1, 0, 1]"#), "limits.velocity[1]"),
        ("negative-limit", GOOD.replace(r#""acceleration": [4, 4, 4]"#, r#""acceleration": [4, 4, -4]"#), "limits.acceleration[2]"),
        ("missing-field", GOOD.replace(r#", "jerk": [40, 40, 40]"#, ""), "limits.jerk"),
        ("missing-target", GOOD.replace(r#""target": {"position": [1.0, -0.5, 0.3], "velocity": [0, 0, 0]},"#, ""), "target"),
        ("bad-json", GOOD.replace('}', ""), "not valid JSON"),
        ("not-a-number", GOOD.replace("[0.0, 0.5, -0.2]", r#"[0.0, "a", -0.2]"#), "start.position[1]"),
        ("bad-period", GOOD.replace("0.004}", "-1}"), "control_period"),
        ("target-too-fast", GOOD.replace(r#""velocity": [0, 0, 0]"#, r#""velocity": [0, 5, 0]"#), "target.velocity[1]"),
        ("unknown-field", GOOD.replace("\"control_period\"", "\"period\""), "period"),
        ("no-dofs", r#"{"start": {"position": []}, "target": {"position": []}, "limits": {"velocity": [], "acceleration": [], "jerk": []}}"#.to_string(), "start.position"),
    ];
    for (name, request, field) in cases {
        let output = plan(&format!("{name}.json"), &request);
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert_eq!(output.status.code(), Some(2), "{name}: {stderr}");
        assert!(output.stdout.is_empty(), "{name}: something on stdout");
        assert!(
            stderr.contains(field),
            "{name}: `{stderr}` does not name {field}"
        );
        assert_eq!(
            stderr.trim_end().lines().count(),
            1,
            "{name}: one line, got `{stderr}`"
        );
    }
}

#[test]
fn fifteen_dofs_are_refused() {
    let fifteen = |v: f64| format!("[{}]", vec![v.to_string(); 15].join(", "));
    let request = format!(
        r#"{{"start": {{"position": {}}}, "target": {{"position": {}}}, "limits": {{"velocity": {}, "acceleration": {}, "jerk": {}}}}}"#,
        fifteen(0.0),
        fifteen(1.0),
        fifteen(1.0),
        fifteen(1.0),
        fifteen(1.0)
    );
    let output = plan("fifteen.json", &request);
    assert_eq!(output.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&output.stderr).contains("1 to 14"));
}

#[test]
fn a_missing_request_file_exits_2() {
    let output = Command::new(env!("CARGO_BIN_EXE_executor-rs"))
        .args(["plan", "--request", "/nonexistent/request.json"])
        .output()
        .unwrap();
    assert_eq!(output.status.code(), Some(2));
    assert!(output.stdout.is_empty());
}

#[test]
fn run_refuses_a_mismatching_registry_with_exit_3() {
    let registry: serde_json::Value =
        serde_json::from_str(executor_rs::registry::EMBEDDED_REGISTRY).unwrap();
    let mut bad = registry.clone();
    for entry in bad["entries"].as_array_mut().unwrap() {
        if entry["key"] == "ltodo/executor/setpoint" {
            entry["message"] = "ltodo_msgs.RobotState".into();
        }
    }
    let path = scratch_file("bad-registry.json", &bad.to_string());
    let output = Command::new(env!("CARGO_BIN_EXE_executor-rs"))
        .args(["run", "--registry"])
        .arg(&path)
        // Nothing listens here: the node must refuse before connecting.
        .args(["--connect", "tcp/127.0.0.1:9", "--log-format", "json"])
        .output()
        .unwrap();
    let _ = std::fs::remove_file(path);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(3), "{stderr}");
    assert!(
        stderr.contains("ltodo/executor/setpoint") && stderr.contains("ltodo_msgs.RobotState"),
        "{stderr}"
    );
}

#[test]
fn run_refuses_bad_configuration_with_exit_2() {
    let output = Command::new(env!("CARGO_BIN_EXE_executor-rs"))
        .arg("run")
        .env("LTODO_CONTROL_PERIOD_MS", "soon")
        .output()
        .unwrap();
    assert_eq!(output.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&output.stderr).contains("LTODO_CONTROL_PERIOD_MS"));
}

#[test]
fn run_without_a_router_fails_cleanly() {
    let output = Command::new(env!("CARGO_BIN_EXE_executor-rs"))
        .args(["run", "--connect", "tcp/127.0.0.1:9"])
        .output()
        .unwrap();
    assert_eq!(output.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&output.stderr).contains("Zenoh"));
}

#[test]
fn bench_reports_the_machine_check_and_refuses_a_bad_length() {
    let bad = Command::new(env!("CARGO_BIN_EXE_executor-rs"))
        .args(["bench", "--check-seconds=-1"])
        .output()
        .unwrap();
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--check-seconds"));
    let out = Command::new(env!("CARGO_BIN_EXE_executor-rs"))
        .args(["bench", "--samples", "1", "--seconds", "0.2"])
        .args(["--check-seconds", "0.4"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let check = &json["check"];
    let spun = check["seconds"].as_f64().unwrap();
    // It spun, and only inside the 0.4 s asked for (three quarters spinning, a quarter asleep on
    // an idle machine; how much of it a busy machine leaves is not the verdict).
    assert!(spun > 0.0 && spun <= 0.4, "{spun}");
    let (over_100us, over_1ms) = (
        check["over_100us"].as_u64().unwrap(),
        check["over_1ms"].as_u64().unwrap(),
    );
    assert!(over_1ms <= over_100us);
    assert!(check["total_ms"].as_f64().unwrap() * 1e3 >= check["max_us"].as_f64().unwrap() - 1e-6);
    assert!(!check["kernel_preemption"].as_str().unwrap().is_empty());
    assert!(String::from_utf8_lossy(&out.stderr).contains("Machine check before the jitter runs"));
}

//! The built `executor-rs run` against a Zenoh router started inside the test, on loopback:
//! liveliness, status, a streamed motion, a rejection that streams nothing, clean SIGTERM exit.
//!
//! Every wait is on an event (a reply, a sample, the process exiting), bounded by [`HANG`], which
//! only catches a hang: how fast a busy machine gets there is not the verdict.

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use executor_rs::limits::LEFT_HOME;
use executor_rs::msgs::{self, motion_command::Primitive, Arm, ErrorCode};
use prost::Message;
use zenoh::Wait;

/// Bounds every wait: far longer than anything here takes, even on a loaded machine.
const HANG: Duration = Duration::from_secs(120);

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn session(mode: &str, endpoint: &str) -> zenoh::Session {
    let mut config = zenoh::Config::default();
    config.insert_json5("mode", &format!("\"{mode}\"")).unwrap();
    let key = if mode == "router" {
        "listen/endpoints"
    } else {
        "connect/endpoints"
    };
    config
        .insert_json5(key, &format!("[\"{endpoint}\"]"))
        .unwrap();
    config
        .insert_json5("scouting/multicast/enabled", "false")
        .unwrap();
    zenoh::open(config).wait().unwrap()
}

/// Kills the executor if the test fails half-way.
struct Executor(Child);

impl Drop for Executor {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn command(client: &zenoh::Session, command: &msgs::MotionCommand) -> (msgs::CommandAck, String) {
    let replies = client
        .get(executor_rs::registry::KEY_COMMAND)
        .payload(command.encode_to_vec())
        .timeout(HANG)
        .wait()
        .unwrap();
    let reply = replies.recv().expect("one reply");
    let sample = reply.result().expect("an ok reply");
    (
        msgs::CommandAck::decode(&*sample.payload().to_bytes()).unwrap(),
        sample.encoding().to_string(),
    )
}

#[test]
fn executor_serves_status_and_streams_a_motion_over_zenoh() {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let router = session("router", &endpoint);
    let executor = Executor(
        Command::new(env!("CARGO_BIN_EXE_executor-rs"))
            .args([
                "run",
                "--instance",
                "e2e-test",
                "--control-period-ms",
                "2",
                "--connect",
                &endpoint,
            ])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let client = session("client", &endpoint);

    // Liveliness: the token appears once the executor is ready.
    let started = Instant::now();
    loop {
        let replies = client
            .liveliness()
            .get("ltodo/alive/executor/e2e-test")
            .timeout(Duration::from_millis(500))
            .wait()
            .unwrap();
        if replies.recv().is_ok() {
            break;
        }
        assert!(started.elapsed() < HANG, "the executor never became alive");
        std::thread::sleep(Duration::from_millis(100));
    }

    // Status on the wildcard every monitor uses. The token and the status queryable are declared
    // one after the other, so the router may know the token first: ask until the status answers.
    let reply = loop {
        let replies = client.get("ltodo/status/**").timeout(HANG).wait().unwrap();
        if let Ok(reply) = replies.recv() {
            break reply;
        }
        assert!(
            started.elapsed() < HANG,
            "the executor's status never answered"
        );
        std::thread::sleep(Duration::from_millis(100));
    };
    let sample = reply.result().unwrap();
    assert_eq!(sample.key_expr().as_str(), "ltodo/status/executor/e2e-test");
    assert_eq!(
        sample.encoding().to_string(),
        "application/protobuf;ltodo_msgs.ServiceStatus"
    );
    let status = msgs::ServiceStatus::decode(&*sample.payload().to_bytes()).unwrap();
    assert_eq!(status.service, "executor");
    assert_eq!(status.instance, "e2e-test");
    assert_eq!(status.state, msgs::ServiceState::Ready as i32);
    assert_eq!(status.version, env!("CARGO_PKG_VERSION"));
    assert_eq!(
        status.registry_digest,
        executor_rs::registry::digest(executor_rs::registry::EMBEDDED_REGISTRY.as_bytes())
    );
    assert!(status.capabilities.contains(&"joint_move".to_string()));
    // No robot publishes its state here: the executor started at home, and says so.
    let start_state = status.details.iter().find(|kv| kv.key == "start_state");
    assert_eq!(start_state.map(|kv| kv.value.as_str()), Some("home"));

    let setpoints = client
        .declare_subscriber(executor_rs::registry::KEY_SETPOINT)
        .wait()
        .unwrap();
    let results = client
        .declare_subscriber(executor_rs::registry::KEY_RESULT)
        .wait()
        .unwrap();
    // No pause here: the subscriptions go to the router before the command on the same link, and
    // the router passes them on to the executor before it forwards the command, so the executor
    // knows of them when it starts streaming (the Python ExecutorClient relies on the same order).

    let mut target = LEFT_HOME;
    target[0] += 0.3;
    let (ack, encoding) = command(
        &client,
        &msgs::MotionCommand {
            header: None,
            command_id: 1001,
            primitive: Some(Primitive::JointMove(msgs::JointMove {
                arm: Arm::Left as i32,
                left: Some(msgs::JointVector {
                    values: target.to_vec(),
                }),
                right: None,
                speed_scale: 1.0,
            })),
        },
    );
    assert_eq!(encoding, "application/protobuf;ltodo_msgs.CommandAck");
    assert!(ack.accepted, "{ack:?}");
    assert_eq!(ack.command_id, 1001);

    let mut received = Vec::new();
    while received.len() < ack.planned_setpoints as usize {
        let sample = setpoints
            .recv_timeout(HANG)
            .unwrap()
            .expect("setpoints keep coming");
        received.push(msgs::JointSetpoint::decode(&*sample.payload().to_bytes()).unwrap());
    }
    for (k, s) in received.iter().enumerate() {
        assert_eq!(s.command_id, 1001);
        assert_eq!(s.index as usize, k);
        assert_eq!(s.last, k + 1 == received.len());
    }
    assert_eq!(
        received
            .last()
            .unwrap()
            .left_position
            .as_ref()
            .unwrap()
            .values,
        target.to_vec()
    );
    let result = results.recv_timeout(HANG).unwrap().expect("a result");
    let result = msgs::MotionResult::decode(&*result.payload().to_bytes()).unwrap();
    assert_eq!(result.command_id, 1001);
    assert_eq!(result.status, msgs::MotionStatus::Succeeded as i32);
    assert_eq!(result.setpoints_sent, ack.planned_setpoints);

    // A rejected command streams nothing.
    let (ack, _) = command(
        &client,
        &msgs::MotionCommand {
            header: None,
            command_id: 1002,
            primitive: Some(Primitive::JointMove(msgs::JointMove {
                arm: Arm::Left as i32,
                left: Some(msgs::JointVector {
                    values: vec![0.0; 6],
                }),
                right: None,
                speed_scale: 1.0,
            })),
        },
    );
    assert!(!ack.accepted);
    assert_eq!(ack.error.unwrap().code, ErrorCode::WrongLength as i32);
    assert!(setpoints
        .recv_timeout(Duration::from_millis(300))
        .unwrap()
        .is_none());

    // SIGTERM: clean exit with code 0 (how long it took is printed; the bound only catches a hang).
    let mut executor = executor;
    let pid = executor.0.id().to_string();
    let stop = Instant::now();
    assert!(Command::new("kill")
        .args(["-TERM", &pid])
        .status()
        .unwrap()
        .success());
    let code = loop {
        if let Some(status) = executor.0.try_wait().unwrap() {
            break status.code();
        }
        assert!(stop.elapsed() < HANG, "the executor did not stop");
        std::thread::sleep(Duration::from_millis(10));
    };
    assert_eq!(code, Some(0));
    println!("stopped {:?} after SIGTERM", stop.elapsed());

    setpoints.undeclare().wait().unwrap();
    results.undeclare().wait().unwrap();
    client.close().wait().unwrap();
    router.close().wait().unwrap();
}

/// A robot state message at `position` (left arm then right), at rest.
fn robot_state(position: &[f64; executor_rs::limits::ROBOT_DOFS]) -> msgs::RobotState {
    let (left, right) = position.split_at(executor_rs::limits::ARM_DOFS);
    msgs::RobotState {
        left_position: Some(msgs::JointVector {
            values: left.to_vec(),
        }),
        right_position: Some(msgs::JointVector {
            values: right.to_vec(),
        }),
        ..Default::default()
    }
}

fn status_details(
    client: &zenoh::Session,
    instance: &str,
) -> std::collections::HashMap<String, String> {
    let replies = client
        .get(format!("ltodo/status/executor/{instance}"))
        .timeout(HANG)
        .wait()
        .unwrap();
    let reply = replies.recv().expect("a status reply");
    let status =
        msgs::ServiceStatus::decode(&*reply.result().unwrap().payload().to_bytes()).unwrap();
    status
        .details
        .into_iter()
        .map(|kv| (kv.key, kv.value))
        .collect()
}

#[test]
fn an_executor_started_beside_a_robot_starts_where_it_is_and_refuses_a_jump() {
    use executor_rs::limits::{robot_home, ARM_DOFS};
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::{Arc, Mutex};

    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let router = session("router", &endpoint);
    // The robot (a driver, or the simulator): its measured state at 100 Hz, arms away from home,
    // as an executor killed mid-primitive leaves them.
    let mut away = robot_home();
    away[0] += 0.4;
    away[3] -= 0.3;
    let pose = Arc::new(Mutex::new(away));
    let stop = Arc::new(AtomicBool::new(false));
    let robot = {
        let client = session("client", &endpoint);
        let (pose, stop) = (pose.clone(), stop.clone());
        std::thread::spawn(move || {
            let publisher = client
                .declare_publisher(executor_rs::registry::KEY_ROBOT_STATE)
                .wait()
                .unwrap();
            while !stop.load(Ordering::SeqCst) {
                let q = *pose.lock().unwrap();
                publisher
                    .put(robot_state(&q).encode_to_vec())
                    .wait()
                    .unwrap();
                std::thread::sleep(Duration::from_millis(10));
            }
            publisher.undeclare().wait().unwrap();
            client.close().wait().unwrap();
        })
    };
    let _executor = Executor(
        Command::new(env!("CARGO_BIN_EXE_executor-rs"))
            .args([
                "run",
                "--instance",
                "e2e-restart",
                "--initial-state-wait-ms",
                "120000",
                "--connect",
                &endpoint,
            ])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let client = session("client", &endpoint);
    let started = Instant::now();
    loop {
        let replies = client
            .liveliness()
            .get("ltodo/alive/executor/e2e-restart")
            .timeout(Duration::from_millis(500))
            .wait()
            .unwrap();
        if replies.recv().is_ok() {
            break;
        }
        assert!(started.elapsed() < HANG, "the executor never became alive");
        std::thread::sleep(Duration::from_millis(100));
    }
    let details = status_details(&client, "e2e-restart");
    assert_eq!(details["start_state"], "measured", "{details:?}");

    let setpoints = client
        .declare_subscriber(executor_rs::registry::KEY_SETPOINT)
        .wait()
        .unwrap();
    let results = client
        .declare_subscriber(executor_rs::registry::KEY_RESULT)
        .wait()
        .unwrap();
    let left_move = |id: u64, target: [f64; ARM_DOFS]| msgs::MotionCommand {
        header: None,
        command_id: id,
        primitive: Some(Primitive::JointMove(msgs::JointMove {
            arm: Arm::Left as i32,
            left: Some(msgs::JointVector {
                values: target.to_vec(),
            }),
            right: None,
            speed_scale: 1.0,
        })),
    };

    // Home from where the arms are: the first setpoint is there, not at home.
    let (ack, _) = command(&client, &left_move(2001, LEFT_HOME));
    assert!(ack.accepted, "{ack:?}");
    let first = setpoints.recv_timeout(HANG).unwrap().expect("a setpoint");
    let first = msgs::JointSetpoint::decode(&*first.payload().to_bytes()).unwrap();
    let q = first.left_position.unwrap().values;
    let jump = q
        .iter()
        .zip(&away[..ARM_DOFS])
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(
        jump < 1e-3,
        "first setpoint {jump} rad from the measured state"
    );
    let result = results.recv_timeout(HANG).unwrap().expect("a result");
    let result = msgs::MotionResult::decode(&*result.payload().to_bytes()).unwrap();
    assert_eq!(
        (result.command_id, result.status),
        (2001, msgs::MotionStatus::Succeeded as i32)
    );
    while setpoints
        .recv_timeout(Duration::from_millis(200))
        .unwrap()
        .is_some()
    {}

    // The robot did not follow (it still says `away`): the next motion would start where the
    // robot is not, so it is refused and nothing streams.
    let mut target = LEFT_HOME;
    target[1] += 0.2;
    let (ack, _) = command(&client, &left_move(2002, target));
    assert!(!ack.accepted);
    let error = ack.error.unwrap();
    assert_eq!(
        error.code,
        ErrorCode::StateMismatch as i32,
        "{}",
        error.message
    );
    assert!(setpoints
        .recv_timeout(Duration::from_millis(300))
        .unwrap()
        .is_none());

    // Once the robot is where the executor left it, the same motion runs.
    {
        let mut q = pose.lock().unwrap();
        q[..ARM_DOFS].copy_from_slice(&LEFT_HOME);
    }
    // (asked again until the executor has the new state: the wait is on that, bounded by HANG)
    let moved = Instant::now();
    let mut id = 2003;
    loop {
        let (ack, _) = command(&client, &left_move(id, target));
        if ack.accepted {
            break;
        }
        let code = ack.error.map_or(0, |e| e.code);
        assert_eq!(code, ErrorCode::StateMismatch as i32);
        assert!(
            moved.elapsed() < HANG,
            "the new robot state never reached the executor"
        );
        std::thread::sleep(Duration::from_millis(20));
        id += 1;
    }

    stop.store(true, Ordering::SeqCst);
    robot.join().unwrap();
    setpoints.undeclare().wait().unwrap();
    results.undeclare().wait().unwrap();
    client.close().wait().unwrap();
    router.close().wait().unwrap();
}

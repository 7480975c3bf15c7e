//! Randomized invariants of the planner (the Ruckig test style): no NaN, limits kept, target
//! reached exactly, time monotonic in steps of the control period, duration equal to Ruckig's.

#![allow(clippy::needless_range_loop)] // several arrays indexed by joint

use executor_rs::limits::{robot_limits, JointLimits, ARM_LIMITS};
use executor_rs::planner::{plan, plan_stop, KinematicLimits, KinematicState, Plan, PlanRequest};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const TOL: f64 = 1e-7;

fn joint_limits(dofs: usize) -> Vec<JointLimits> {
    match dofs {
        7 => ARM_LIMITS.to_vec(),
        14 => robot_limits().to_vec(),
        _ => unreachable!(),
    }
}

/// A random move inside the YuMi position limits. `at_rest`: zero start and target velocity and
/// acceleration; otherwise a moving start state and a moving target, both safely reachable.
fn random_request(rng: &mut ChaCha8Rng, dofs: usize, at_rest: bool) -> PlanRequest {
    let joints = joint_limits(dofs);
    let scale: f64 = rng.gen_range(0.1..=1.0);
    let limits = KinematicLimits {
        velocity: joints.iter().map(|j| j.max_velocity * scale).collect(),
        acceleration: joints
            .iter()
            .map(|j| j.max_acceleration * scale * scale)
            .collect(),
        jerk: joints.iter().map(|j| j.max_jerk * scale.powi(3)).collect(),
    };
    let position = |rng: &mut ChaCha8Rng| -> Vec<f64> {
        joints
            .iter()
            .map(|j| rng.gen_range(j.min_position..=j.max_position))
            .collect()
    };
    let mut start = KinematicState::at_rest(position(rng));
    let mut target = KinematicState::at_rest(position(rng));
    if !at_rest {
        for i in 0..dofs {
            let (v, a, j) = (limits.velocity[i], limits.acceleration[i], limits.jerk[i]);
            // |v0| + a0^2 / (2 j) < vmax keeps the start state inside the velocity limit.
            let a0 = rng.gen_range(-0.3..=0.3) * a;
            let margin = v - a0 * a0 / (2.0 * j);
            start.velocity[i] = rng.gen_range(-0.5..=0.5) * margin;
            start.acceleration[i] = a0;
            target.velocity[i] = rng.gen_range(-0.3..=0.3) * v;
        }
    }
    PlanRequest {
        start,
        target,
        limits,
        control_period: 0.004,
    }
}

fn ruckig_duration(request: &PlanRequest) -> f64 {
    let dofs = request.start.position.len();
    let mut input = ruckig::InputParameter::new(dofs);
    input.current_position = request.start.position.clone();
    input.current_velocity = request.start.velocity.clone();
    input.current_acceleration = request.start.acceleration.clone();
    input.target_position = request.target.position.clone();
    input.target_velocity = request.target.velocity.clone();
    input.target_acceleration = request.target.acceleration.clone();
    input.max_velocity = request.limits.velocity.clone();
    input.max_acceleration = request.limits.acceleration.clone();
    input.max_jerk = request.limits.jerk.clone();
    let mut otg = ruckig::Ruckig::new_direct_and_offline(dofs);
    let mut trajectory = ruckig::Trajectory::new_direct(dofs);
    let result = otg.calculate(&mut input, &mut trajectory);
    assert!(
        matches!(result, ruckig::Result::Working | ruckig::Result::Finished),
        "{result:?}"
    );
    trajectory.get_duration()
}

fn check_common(request: &PlanRequest, plan: &Plan, case: &str) {
    let dofs = request.start.position.len();
    let dt = request.control_period;
    let n = plan.setpoints.len();
    assert!(n >= 1, "{case}");
    assert_eq!(plan.dofs(), dofs, "{case}");
    assert!(
        (plan.duration - ruckig_duration(request)).abs() <= 1e-12,
        "{case}: duration"
    );

    // Time: k * dt, then exactly the duration, strictly increasing, last gap in (0, dt].
    for (k, s) in plan.setpoints[..n - 1].iter().enumerate() {
        assert_eq!(s.t, (k + 1) as f64 * dt, "{case}: t of setpoint {k}");
    }
    let last = plan.last();
    assert_eq!(last.t, plan.duration, "{case}");
    if n >= 2 {
        let gap = last.t - plan.setpoints[n - 2].t;
        assert!(gap > 0.0 && gap <= dt + 1e-12, "{case}: last gap {gap}");
    }
    assert!((plan.duration / dt).ceil() as usize >= n - 1, "{case}");

    // Final state is the target, exactly.
    assert_eq!(last.position, request.target.position, "{case}");
    assert_eq!(last.velocity, request.target.velocity, "{case}");
    assert_eq!(last.acceleration, request.target.acceleration, "{case}");

    let mut previous_acc = request.start.acceleration.clone();
    let mut previous_t = 0.0;
    for s in &plan.setpoints {
        for i in 0..dofs {
            let (p, v, a) = (s.position[i], s.velocity[i], s.acceleration[i]);
            assert!(
                p.is_finite() && v.is_finite() && a.is_finite(),
                "{case}: NaN at t={}",
                s.t
            );
            let vmax = request.limits.velocity[i];
            let amax = request.limits.acceleration[i];
            let jmax = request.limits.jerk[i];
            assert!(
                v.abs() <= vmax * (1.0 + TOL) + TOL,
                "{case}: v[{i}]={v} > {vmax} at t={}",
                s.t
            );
            assert!(
                a.abs() <= amax * (1.0 + TOL) + TOL,
                "{case}: a[{i}]={a} > {amax} at t={}",
                s.t
            );
            // Jerk from finite differences of the sampled acceleration.
            let jerk = (a - previous_acc[i]).abs();
            assert!(
                jerk <= jmax * (s.t - previous_t) * (1.0 + 1e-6) + 1e-6,
                "{case}: jerk[{i}] at t={}",
                s.t
            );
        }
        previous_acc.clone_from(&s.acceleration);
        previous_t = s.t;
    }
}

fn run_rest_to_rest(dofs: usize, seed: u64, cases: usize) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let joints = joint_limits(dofs);
    for c in 0..cases {
        let request = random_request(&mut rng, dofs, true);
        let case = format!("{dofs}-DoF rest-to-rest case {c} (seed {seed})");
        let plan = plan(&request).unwrap_or_else(|e| panic!("{case}: {e}"));
        check_common(&request, &plan, &case);
        for s in &plan.setpoints {
            for i in 0..dofs {
                let (a, b) = (request.start.position[i], request.target.position[i]);
                let p = s.position[i];
                // Rest-to-rest profiles do not overshoot, so the YuMi limits hold too.
                assert!(
                    p >= a.min(b) - 1e-9 && p <= a.max(b) + 1e-9,
                    "{case}: overshoot"
                );
                assert!(
                    joints[i].min_position - 1e-9 <= p && p <= joints[i].max_position + 1e-9,
                    "{case}"
                );
            }
            assert!(s.velocity.iter().all(|v| v.is_finite()));
        }
    }
}

#[test]
fn random_7_dof_rest_to_rest_moves_keep_every_invariant() {
    run_rest_to_rest(7, 7, 150);
}

#[test]
fn random_14_dof_rest_to_rest_moves_keep_every_invariant() {
    run_rest_to_rest(14, 14, 150);
}

#[test]
fn random_moving_states_keep_every_invariant() {
    for (dofs, seed) in [(7, 70), (14, 140)] {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        for c in 0..150 {
            let request = random_request(&mut rng, dofs, false);
            let case = format!("{dofs}-DoF moving case {c} (seed {seed})");
            let plan = plan(&request).unwrap_or_else(|e| panic!("{case}: {e}"));
            check_common(&request, &plan, &case);
        }
    }
}

#[test]
fn all_dofs_finish_together() {
    // Time synchronisation: every joint still moves until the end (none is finished early and
    // waiting), checked on a 14-DoF move where every joint travels.
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let request = random_request(&mut rng, 14, true);
    let plan = plan(&request).unwrap();
    let n = plan.setpoints.len();
    assert!(n > 10);
    let before_end = &plan.setpoints[n - 3];
    for i in 0..14 {
        let travel = (request.target.position[i] - request.start.position[i]).abs();
        if travel > 1e-3 {
            assert!(
                before_end.position[i] != request.target.position[i],
                "joint {i} finished early"
            );
        }
    }
}

#[test]
fn stops_from_random_moving_states_reach_rest_within_limits() {
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    for c in 0..100 {
        let request = random_request(&mut rng, 14, false);
        let stop = plan_stop(&request.start, &request.limits, 0.004).unwrap();
        let last = stop.last();
        assert!(last.velocity.iter().all(|v| *v == 0.0), "case {c}");
        assert!(last.acceleration.iter().all(|a| *a == 0.0), "case {c}");
        let mut t = 0.0;
        for s in &stop.setpoints {
            assert!(s.t > t || stop.setpoints.len() == 1);
            t = s.t;
            for i in 0..14 {
                assert!(
                    s.acceleration[i].abs() <= request.limits.acceleration[i] * (1.0 + TOL) + TOL
                );
                assert!(s.position[i].is_finite());
            }
        }
    }
}

#[test]
fn planning_is_deterministic() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let request = random_request(&mut rng, 14, false);
    assert_eq!(plan(&request).unwrap(), plan(&request).unwrap());
}

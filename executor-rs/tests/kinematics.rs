//! FK -> IK round trips across the workspace of both arms, and unreachable poses rejected.

use executor_rs::kinematics::{pose_error, pose_from, IkError, Kinematics, Side};
use executor_rs::limits::{ARM_DOFS, ARM_LIMITS, LEFT_HOME, RIGHT_HOME};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn random_q(rng: &mut ChaCha8Rng) -> [f64; ARM_DOFS] {
    let mut q = [0.0; ARM_DOFS];
    for (v, l) in q.iter_mut().zip(ARM_LIMITS.iter()) {
        *v = rng.gen_range(l.min_position..=l.max_position);
    }
    q
}

fn inside(q: &[f64; ARM_DOFS]) -> bool {
    q.iter().zip(ARM_LIMITS.iter()).all(|(v, l)| l.contains(*v))
}

fn home(side: Side) -> [f64; ARM_DOFS] {
    match side {
        Side::Left => LEFT_HOME,
        Side::Right => RIGHT_HOME,
    }
}

/// Poses from random configurations anywhere inside the limits, solved from a nearby seed
/// (the current pose, as the executor does): every one within 1 mm and 1 degree.
#[test]
fn round_trips_from_a_nearby_seed_are_exact() {
    let kin = Kinematics::embedded();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for side in Side::BOTH {
        for _ in 0..150 {
            let q = random_q(&mut rng);
            let target = kin.fk(side, &q);
            let mut seed = q;
            for v in seed.iter_mut() {
                *v += rng.gen_range(-0.15..0.15);
            }
            let solution = kin
                .ik(side, &target, &seed)
                .expect("reachable by construction");
            assert!(inside(&solution));
            let (dp, dr) = pose_error(&kin.fk(side, &solution), &target);
            assert!(dp < 1e-3, "{side:?} {q:?}: {dp} m");
            assert!(dr < 1f64.to_radians(), "{side:?} {q:?}: {dr} rad");
        }
    }
}

/// The same poses solved from home: the restarts find nearly all of them (the rest are at the
/// edge of the joint ranges, where a local solver started far away can miss), and every answer
/// given is exact and inside the limits.
#[test]
fn round_trips_from_home_mostly_succeed_and_are_exact() {
    let kin = Kinematics::embedded();
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let mut solved = 0;
    let trials = 100;
    for side in Side::BOTH {
        for _ in 0..trials {
            let q = random_q(&mut rng);
            let target = kin.fk(side, &q);
            if let Ok(solution) = kin.ik(side, &target, &home(side)) {
                solved += 1;
                assert!(inside(&solution));
                let (dp, dr) = pose_error(&kin.fk(side, &solution), &target);
                assert!(dp < 1e-3 && dr < 1f64.to_radians(), "{dp} m {dr} rad");
            }
        }
    }
    assert!(
        solved as f64 >= 0.9 * (2 * trials) as f64,
        "{solved} of {}",
        2 * trials
    );
}

/// From the current pose, a small tool move gives a small joint change (nearest solution).
#[test]
fn ik_prefers_the_solution_near_the_seed() {
    let kin = Kinematics::embedded();
    for side in Side::BOTH {
        let start = home(side);
        let pose = kin.fk(side, &start);
        let moved = pose_from(
            [
                pose.translation.x + 0.01,
                pose.translation.y,
                pose.translation.z - 0.01,
            ],
            {
                let c = pose.rotation.coords;
                [c.x, c.y, c.z, c.w]
            },
        );
        let q = kin.ik(side, &moved, &start).unwrap();
        let change = q
            .iter()
            .zip(start.iter())
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(change < 0.3, "{side:?}: {change} rad");
    }
}

#[test]
fn unreachable_poses_are_rejected() {
    let kin = Kinematics::embedded();
    let top_down = [1.0, 0.0, 0.0, 0.0];
    for (side, position) in [
        (Side::Left, [1.5, 0.0, 0.1]),
        (Side::Right, [0.4, 0.0, 1.5]),
        (Side::Left, [0.3, -1.2, 0.05]),
        (Side::Right, [-1.0, -1.0, 0.0]),
    ] {
        let target = pose_from(position, top_down);
        assert!(
            matches!(
                kin.ik(side, &target, &home(side)),
                Err(IkError::Unreachable { .. })
            ),
            "{side:?} {position:?}"
        );
    }
}

#[test]
fn a_bad_description_is_an_error_not_a_panic() {
    assert!(matches!(
        Kinematics::from_urdf_str("<robot name=\"x\"></robot>"),
        Err(IkError::Description(_))
    ));
    assert!(Kinematics::from_urdf_str("not xml").is_err());
}

/// Home against the published ready pose: `yumipy` (Berkeley AUTOLab's YuMi interface) stores,
/// for the left arm at `L_HOME_STATE = [0, -130, 30, 0, 40, 0, 135]` (ABB joints 1-6, 7), the
/// tool pose (0.123, 0.147, 0.124) m, apparently in the body frame (0.1 m above our base) with
/// its default tool 0.156 m past the flange (ours is 0.137 m). The tool offset behind the stored
/// pose is not documented, so this is a sanity check at 1 cm: our kinematics put that point
/// 9 mm from it, where the crossed home (joint 7 at -135 degrees) is 35 cm away. (Its stored
/// right-arm pose is not the mirror image of the left, so it is not used.)
#[test]
fn home_matches_the_published_ready_pose() {
    let kin = Kinematics::embedded();
    let check = |q: &[f64; ARM_DOFS]| -> f64 {
        let tcp = kin.fk(Side::Left, q);
        let z_axis = tcp.rotation * k::nalgebra::Vector3::z();
        let tool = tcp.translation.vector + z_axis * (0.156 - 0.137);
        (tool - k::nalgebra::Vector3::new(0.123, 0.147, 0.124 + 0.1)).norm()
    };
    assert!(check(&LEFT_HOME) < 0.01, "{}", check(&LEFT_HOME));
    let mut crossed = LEFT_HOME;
    crossed[2] = -crossed[2];
    assert!(check(&crossed) > 0.2);
}

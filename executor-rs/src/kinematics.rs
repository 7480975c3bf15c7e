//! Forward and inverse kinematics of both YuMi arms, from the shared URDF.
//!
//! The robot description is parsed at start with `urdf-rs` into a [`k`] kinematic tree (the
//! default is `assets/yumi/yumi.urdf`, embedded at build time; a file can be given instead). Each
//! arm is the serial chain from the root (`world`, the robot base frame) to its tool centre point
//! link, `gripper_l_tcp` or `gripper_r_tcp`; its 7 movable joints come in the URDF order, which
//! is the chain order of the messages (ABB joints 1, 2, 7, 3, 4, 5, 6).
//!
//! The `k` tree is the model; for the hot loops (IK iterations, collision sampling) each arm is
//! also flattened into an [`ArmChain`] (the fixed transforms and axes of its 7 joints), whose
//! allocation-free FK and geometric Jacobian are tested against `k`'s FK
//! ([`Kinematics::fk_reference`]) and finite differences. The inverse kinematics is ours:
//! `k`'s `JacobianIkSolver` clamps into the URDF limits but makes one descent from the current
//! joints (no restarts, so it fails in the first local minimum next to a limit) and cannot list
//! alternative solutions for collision-aware choice, so [`Kinematics::ik`] runs a damped
//! least-squares iteration over the flattened FK and Jacobian, clamps every step into the joint
//! limits ([`crate::limits::ARM_LIMITS`], the same figures as the URDF), starts from the caller's seed
//! (the current pose, so the nearest solution is preferred) and, when that does not converge,
//! from a fixed sequence of pseudo-random configurations (deterministic: the same request always
//! gives the same answer). A target none of them reaches within [`IkParameters`] tolerances is
//! [`IkError::Unreachable`].

use k::nalgebra::{
    self as na, Isometry3, Matrix6, Matrix6x1, Translation3, Unit, UnitQuaternion, Vector3, Vector6,
};

use crate::limits::{ARM_DOFS, ARM_LIMITS};

/// The shared YuMi description, embedded at build time.
pub const EMBEDDED_URDF: &str = include_str!("../../assets/yumi/yumi.urdf");

/// One YuMi arm.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Side {
    /// The left arm (joints 0..7 of a 14-joint vector).
    Left,
    /// The right arm (joints 7..14 of a 14-joint vector).
    Right,
}

impl Side {
    /// Both sides, left first.
    pub const BOTH: [Side; 2] = [Side::Left, Side::Right];

    /// Offset of this arm's joints in a 14-joint vector.
    pub fn offset(self) -> usize {
        match self {
            Side::Left => 0,
            Side::Right => ARM_DOFS,
        }
    }

    /// `l` or `r`, as in the URDF names.
    pub fn letter(self) -> &'static str {
        match self {
            Side::Left => "l",
            Side::Right => "r",
        }
    }

    /// The other arm.
    pub fn other(self) -> Side {
        match self {
            Side::Left => Side::Right,
            Side::Right => Side::Left,
        }
    }
}

/// Tolerances and effort of the inverse kinematics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkParameters {
    /// Position tolerance, metres (0.1 mm: ten times finer than what the callers need).
    pub position_tolerance: f64,
    /// Orientation tolerance, radians (about 0.01 degrees).
    pub orientation_tolerance: f64,
    /// Iterations per start.
    pub max_iterations: usize,
    /// Starts after the seed (pseudo-random configurations inside the limits).
    pub restarts: usize,
    /// Damping of the least-squares step (metres-equivalent); keeps steps bounded near
    /// singularities.
    pub damping: f64,
    /// Largest joint step per iteration, radians.
    pub max_step: f64,
}

impl Default for IkParameters {
    fn default() -> Self {
        Self {
            position_tolerance: 1e-4,
            orientation_tolerance: 2e-4,
            max_iterations: 120,
            restarts: 24,
            damping: 0.02,
            max_step: 0.3,
        }
    }
}

/// Why the kinematics could not be built or solved.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IkError {
    /// The robot description is unusable.
    #[error("robot description: {0}")]
    Description(String),
    /// No joint configuration inside the limits reaches the pose.
    #[error("no joint configuration inside the limits reaches the pose (best: {position_error_mm:.1} mm, {orientation_error_deg:.2} deg away)")]
    Unreachable {
        /// Smallest position error found, millimetres.
        position_error_mm: f64,
        /// Orientation error of that solution, degrees.
        orientation_error_deg: f64,
    },
}

/// Kinematic model of both arms (and, through [`Kinematics::chain`], of every link).
///
/// The `k` tree keeps the joint positions of its last evaluation, so a model is `Send` but not
/// `Sync`: share it behind a `Mutex` (as the supervisor does), never between threads at once.
pub struct Kinematics {
    chain: k::Chain<f64>,
    arms: [k::SerialChain<f64>; 2],
    flat: [ArmChain; 2],
    /// IK tolerances and effort.
    pub parameters: IkParameters,
    not_sync: std::marker::PhantomData<std::cell::Cell<()>>,
}

impl std::fmt::Debug for Kinematics {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Kinematics")
            .field("dof", &self.chain.dof())
            .field("parameters", &self.parameters)
            .finish()
    }
}

/// Position error (metres) and orientation error (radians) between two poses.
pub fn pose_error(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    let dp = (a.translation.vector - b.translation.vector).norm();
    let dr = a.rotation.angle_to(&b.rotation);
    (dp, dr)
}

/// A pose from a position (metres) and a unit quaternion given as (x, y, z, w).
pub fn pose_from(position: [f64; 3], quaternion_xyzw: [f64; 4]) -> Isometry3<f64> {
    let [x, y, z, w] = quaternion_xyzw;
    Isometry3::from_parts(
        Translation3::new(position[0], position[1], position[2]),
        UnitQuaternion::from_quaternion(na::Quaternion::new(w, x, y, z)),
    )
}

/// A flattened copy of one arm's serial chain from the `k` tree, for the hot loops (IK
/// iterations, collision sampling): the fixed transform before each of the 7 revolute joints,
/// their axes, and the fixed transform from the last joint to the tool centre point. Evaluating
/// it allocates nothing and takes no lock; it is checked against `k`'s forward kinematics in the
/// tests (`tests/kinematics.rs`).
#[derive(Debug, Clone)]
pub struct ArmChain {
    /// Per joint: the transform from the previous joint's frame (after its rotation; the root for
    /// the first) to this joint's frame before its rotation.
    pre: [Isometry3<f64>; ARM_DOFS],
    /// Per joint: the rotation axis in its own frame.
    axes: [Unit<Vector3<f64>>; ARM_DOFS],
    /// From the last joint's frame to the tool centre point.
    tool: Isometry3<f64>,
}

impl ArmChain {
    /// The chain of `serial` (7 revolute joints; fixed joints in between are folded in).
    fn from_serial(serial: &k::SerialChain<f64>) -> Result<Self, IkError> {
        let mut pre = [Isometry3::identity(); ARM_DOFS];
        let mut axes = [Vector3::z_axis(); ARM_DOFS];
        let mut pending = Isometry3::identity();
        let mut n = 0;
        for node in serial.iter() {
            let joint = node.joint();
            match joint.joint_type {
                k::JointType::Fixed => pending *= joint.origin(),
                k::JointType::Rotational { axis } if n < ARM_DOFS => {
                    pre[n] = pending * joint.origin();
                    axes[n] = axis;
                    pending = Isometry3::identity();
                    n += 1;
                }
                _ => {
                    return Err(IkError::Description(format!(
                        "joint `{}` of an arm chain is neither fixed nor one of {ARM_DOFS} revolute joints",
                        joint.name
                    )))
                }
            }
        }
        if n != ARM_DOFS {
            return Err(IkError::Description(format!(
                "an arm chain has {n} revolute joints, not {ARM_DOFS}"
            )));
        }
        Ok(Self {
            pre,
            axes,
            tool: pending,
        })
    }

    /// World frames after each joint's rotation (frame `k` carries link `k + 1`), for joints `q`.
    pub fn frames(&self, q: &[f64]) -> [Isometry3<f64>; ARM_DOFS] {
        let mut frames = [Isometry3::identity(); ARM_DOFS];
        let mut t = Isometry3::identity();
        for (k, frame) in frames.iter_mut().enumerate() {
            t = t * self.pre[k] * UnitQuaternion::from_axis_angle(&self.axes[k], q[k]);
            *frame = t;
        }
        frames
    }

    /// Tool centre point pose for joints `q`.
    pub fn tool(&self, q: &[f64]) -> Isometry3<f64> {
        self.frames(q)[ARM_DOFS - 1] * self.tool
    }

    /// The fixed transform from joint `j - 1`'s frame (after its rotation; the root for `j = 0`)
    /// to joint `j`'s frame before its rotation.
    pub fn joint_offset(&self, j: usize) -> &Isometry3<f64> {
        &self.pre[j]
    }

    /// The fixed transform from the last joint's frame to the tool centre point.
    pub fn tool_offset(&self) -> &Isometry3<f64> {
        &self.tool
    }

    /// Tool pose and geometric Jacobian (rows: linear then angular velocity, world frame).
    fn tool_and_jacobian(&self, q: &[f64]) -> (Isometry3<f64>, na::SMatrix<f64, 6, 7>) {
        let frames = self.frames(q);
        let tool = frames[ARM_DOFS - 1] * self.tool;
        let p = tool.translation.vector;
        let mut j = na::SMatrix::<f64, 6, 7>::zeros();
        for (k, frame) in frames.iter().enumerate() {
            let axis = frame.rotation * self.axes[k].into_inner();
            let linear = axis.cross(&(p - frame.translation.vector));
            for r in 0..3 {
                j[(r, k)] = linear[r];
                j[(r + 3, k)] = axis[r];
            }
        }
        (tool, j)
    }
}

/// Small deterministic generator for the IK restarts (SplitMix64).
struct SplitMix(u64);

impl SplitMix {
    fn next_unit(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64
    }
}

fn clamp_to_limits(q: &mut [f64; ARM_DOFS]) {
    for (value, limit) in q.iter_mut().zip(ARM_LIMITS.iter()) {
        *value = value.clamp(limit.min_position, limit.max_position);
    }
}

impl Kinematics {
    /// The model of the embedded `assets/yumi/yumi.urdf`.
    pub fn embedded() -> Self {
        Self::from_urdf_str(EMBEDDED_URDF).expect("the embedded URDF is valid")
    }

    /// The model of a URDF file.
    pub fn from_urdf_file(path: &std::path::Path) -> Result<Self, IkError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| IkError::Description(format!("cannot read {}: {e}", path.display())))?;
        Self::from_urdf_str(&text)
    }

    /// The model of a URDF document. It must have the links `gripper_l_tcp` and `gripper_r_tcp`
    /// with 7 movable joints between each and the root.
    pub fn from_urdf_str(urdf: &str) -> Result<Self, IkError> {
        let robot = urdf_rs::read_from_string(urdf)
            .map_err(|e| IkError::Description(format!("not a valid URDF: {e}")))?;
        let chain = k::Chain::<f64>::from(&robot);
        let arm = |side: Side| -> Result<k::SerialChain<f64>, IkError> {
            let link = format!("gripper_{}_tcp", side.letter());
            let node = chain
                .find_link(&link)
                .ok_or_else(|| IkError::Description(format!("no link `{link}`")))?;
            let serial = k::SerialChain::from_end(node);
            if serial.dof() != ARM_DOFS {
                return Err(IkError::Description(format!(
                    "the chain to `{link}` has {} movable joints, not {ARM_DOFS}",
                    serial.dof()
                )));
            }
            Ok(serial)
        };
        let arms = [arm(Side::Left)?, arm(Side::Right)?];
        let flat = [
            ArmChain::from_serial(&arms[0])?,
            ArmChain::from_serial(&arms[1])?,
        ];
        Ok(Self {
            chain,
            arms,
            flat,
            parameters: IkParameters::default(),
            not_sync: std::marker::PhantomData,
        })
    }

    /// The whole kinematic tree (for the collision model).
    pub fn chain(&self) -> &k::Chain<f64> {
        &self.chain
    }

    fn arm(&self, side: Side) -> &k::SerialChain<f64> {
        match side {
            Side::Left => &self.arms[0],
            Side::Right => &self.arms[1],
        }
    }

    /// The flattened chain of `side` (allocation-free FK and Jacobian).
    pub fn arm_chain(&self, side: Side) -> &ArmChain {
        match side {
            Side::Left => &self.flat[0],
            Side::Right => &self.flat[1],
        }
    }

    /// Pose of the tool centre point of `side` from `k`'s own forward kinematics (the reference
    /// the flattened [`ArmChain`] is tested against).
    pub fn fk_reference(&self, side: Side, q: &[f64; ARM_DOFS]) -> Isometry3<f64> {
        let arm = self.arm(side);
        arm.set_joint_positions_unchecked(q);
        arm.end_transform()
    }

    /// Pose of the tool centre point of `side` in the robot base frame for joints `q` (chain
    /// order, radians), from the flattened chain.
    pub fn fk(&self, side: Side, q: &[f64; ARM_DOFS]) -> Isometry3<f64> {
        self.arm_chain(side).tool(q)
    }

    /// Sets all 14 joints (left then right) and updates every link's world transform.
    pub fn set_robot(&self, q: &[f64]) {
        for side in Side::BOTH {
            let o = side.offset();
            self.arm(side)
                .set_joint_positions_unchecked(&q[o..o + ARM_DOFS]);
        }
        self.chain.update_transforms();
    }

    /// Joints of `side` (chain order, radians, inside the limits) that put the tool centre point
    /// at `target`, preferring the solution nearest `seed`.
    pub fn ik(
        &self,
        side: Side,
        target: &Isometry3<f64>,
        seed: &[f64; ARM_DOFS],
    ) -> Result<[f64; ARM_DOFS], IkError> {
        let p = self.parameters;
        let mut best = (f64::INFINITY, f64::INFINITY);
        let mut start = *seed;
        clamp_to_limits(&mut start);
        // Deterministic restarts: seeded from the target, so equal requests give equal answers.
        let t = target.translation.vector;
        let mut rng = SplitMix(
            (t.x * 1e6) as i64 as u64
                ^ ((t.y * 1e6) as i64 as u64).rotate_left(21)
                ^ ((t.z * 1e6) as i64 as u64).rotate_left(42)
                ^ side.offset() as u64,
        );
        for attempt in 0..=p.restarts {
            if attempt > 0 {
                for (i, limit) in ARM_LIMITS.iter().enumerate() {
                    // Restarts stay within the middle 80 % of each range, where convergence is
                    // better, and near the seed for the first few.
                    let u = rng.next_unit();
                    let span = limit.max_position - limit.min_position;
                    let random = limit.min_position + span * (0.1 + 0.8 * u);
                    let w = (attempt as f64 / 6.0).min(1.0);
                    start[i] = (1.0 - w) * seed[i] + w * random;
                }
                clamp_to_limits(&mut start);
            }
            let (q, err) = self.solve_from(side, target, start);
            if err.0 <= p.position_tolerance && err.1 <= p.orientation_tolerance {
                return Ok(q);
            }
            if err.0 < best.0 {
                best = err;
            }
        }
        Err(IkError::Unreachable {
            position_error_mm: best.0 * 1e3,
            orientation_error_deg: best.1.to_degrees(),
        })
    }

    /// Up to `count` distinct solutions for `target` (joint vectors at least 0.2 rad apart in
    /// some joint), nearest to `seed` first: the seed's own descent, then the restarts. Empty
    /// when the pose is unreachable. Callers that must avoid collisions try them in order.
    pub fn ik_candidates(
        &self,
        side: Side,
        target: &Isometry3<f64>,
        seed: &[f64; ARM_DOFS],
        count: usize,
    ) -> Vec<[f64; ARM_DOFS]> {
        let p = self.parameters;
        let mut found: Vec<[f64; ARM_DOFS]> = Vec::new();
        let mut rng = SplitMix(0x5EED ^ side.offset() as u64);
        let mut start = *seed;
        clamp_to_limits(&mut start);
        for attempt in 0..=(p.restarts * 2) {
            if found.len() >= count {
                break;
            }
            if attempt > 0 {
                for (i, limit) in ARM_LIMITS.iter().enumerate() {
                    let span = limit.max_position - limit.min_position;
                    start[i] = limit.min_position + span * (0.1 + 0.8 * rng.next_unit());
                }
            }
            let (q, err) = self.solve_from(side, target, start);
            let ok = err.0 <= p.position_tolerance && err.1 <= p.orientation_tolerance;
            let distinct = found.iter().all(|f| {
                f.iter()
                    .zip(q.iter())
                    .map(|(a, b)| (a - b).abs())
                    .fold(0.0, f64::max)
                    > 0.2
            });
            if ok && distinct {
                found.push(q);
            }
        }
        let distance = |q: &[f64; ARM_DOFS]| -> f64 {
            q.iter().zip(seed.iter()).map(|(a, b)| (a - b).abs()).sum()
        };
        found.sort_by(|a, b| distance(a).total_cmp(&distance(b)));
        found
    }

    /// One damped least-squares descent from `q`; returns the final joints and pose error.
    /// Allocation-free: fixed-size matrices over the flattened chain.
    fn solve_from(
        &self,
        side: Side,
        target: &Isometry3<f64>,
        mut q: [f64; ARM_DOFS],
    ) -> ([f64; ARM_DOFS], (f64, f64)) {
        let p = self.parameters;
        let arm = self.arm_chain(side);
        let lambda2 = p.damping * p.damping;
        let mut err = (f64::INFINITY, f64::INFINITY);
        for _ in 0..p.max_iterations {
            let (current, j) = arm.tool_and_jacobian(&q);
            err = pose_error(&current, target);
            if err.0 <= p.position_tolerance && err.1 <= p.orientation_tolerance {
                break;
            }
            let dp: Vector3<f64> = target.translation.vector - current.translation.vector;
            let dr = (target.rotation * current.rotation.inverse()).scaled_axis();
            let e: Matrix6x1<f64> = Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z);
            let jjt: Matrix6<f64> = j * j.transpose() + Matrix6::identity() * lambda2;
            let Some(chol) = jjt.cholesky() else {
                break;
            };
            let dq = j.transpose() * chol.solve(&e);
            let norm = dq.norm();
            let scale = if norm > p.max_step {
                p.max_step / norm
            } else {
                1.0
            };
            for i in 0..ARM_DOFS {
                q[i] += dq[i] * scale;
            }
            clamp_to_limits(&mut q);
        }
        (q, err)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::limits::{LEFT_HOME, RIGHT_HOME};

    #[test]
    fn embedded_model_has_two_seven_joint_arms() {
        let kin = Kinematics::embedded();
        let left = kin.fk(Side::Left, &LEFT_HOME);
        let right = kin.fk(Side::Right, &RIGHT_HOME);
        // The homes mirror each other through the y = 0 plane, each hand on its own side, in
        // front of the body and above the table.
        assert!((left.translation.x - right.translation.x).abs() < 1e-3);
        assert!((left.translation.y + right.translation.y).abs() < 1e-3);
        assert!((left.translation.z - right.translation.z).abs() < 1e-3);
        assert!(left.translation.y > 0.1, "{left}");
        assert!(
            left.translation.x > 0.05 && left.translation.z > 0.1,
            "{left}"
        );
    }

    #[test]
    fn the_flattened_chains_agree_with_k() {
        let kin = Kinematics::embedded();
        let mut rng = SplitMix(3);
        for side in Side::BOTH {
            for _ in 0..200 {
                let mut q = [0.0; ARM_DOFS];
                for (v, l) in q.iter_mut().zip(ARM_LIMITS.iter()) {
                    *v = l.min_position + (l.max_position - l.min_position) * rng.next_unit();
                }
                let (dp, dr) = pose_error(&kin.fk(side, &q), &kin.fk_reference(side, &q));
                assert!(dp < 1e-12 && dr < 1e-9, "{side:?} {q:?}: {dp} {dr}");
            }
        }
    }

    #[test]
    fn the_jacobian_matches_finite_differences() {
        let kin = Kinematics::embedded();
        let chain = kin.arm_chain(Side::Right);
        let q = [0.3, -1.0, 0.5, 0.2, -0.4, 0.6, 0.1];
        let (tool, j) = chain.tool_and_jacobian(&q);
        let h = 1e-7;
        for k in 0..ARM_DOFS {
            let mut qh = q;
            qh[k] += h;
            let moved = chain.tool(&qh);
            let dp = (moved.translation.vector - tool.translation.vector) / h;
            let dr = (moved.rotation * tool.rotation.inverse()).scaled_axis() / h;
            for r in 0..3 {
                assert!((j[(r, k)] - dp[r]).abs() < 1e-5, "linear {r} {k}");
                assert!((j[(r + 3, k)] - dr[r]).abs() < 1e-5, "angular {r} {k}");
            }
        }
    }

    #[test]
    fn ik_from_the_seed_returns_the_seed_pose() {
        let kin = Kinematics::embedded();
        let target = kin.fk(Side::Left, &LEFT_HOME);
        let q = kin.ik(Side::Left, &target, &LEFT_HOME).unwrap();
        let (dp, dr) = pose_error(&kin.fk(Side::Left, &q), &target);
        assert!(dp < 1e-4 && dr < 1e-3);
    }

    #[test]
    fn far_poses_are_unreachable() {
        let kin = Kinematics::embedded();
        let target = pose_from([2.0, 0.0, 0.5], [1.0, 0.0, 0.0, 0.0]);
        assert!(matches!(
            kin.ik(Side::Right, &target, &RIGHT_HOME),
            Err(IkError::Unreachable { .. })
        ));
    }
}

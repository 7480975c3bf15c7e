//! Collision checks of planned motions: the robot's links against the table, against the other
//! arm and against themselves, along the whole sampled path, with a guaranteed clearance.
//!
//! **Geometry.** One *part* per URDF collision shape, placed by the flattened arm chains of
//! [`Kinematics`] (no `k` tree locking in the loop). The generator writes every arm link as a
//! cylinder from the link origin to the next joint with a sphere of the same radius at each end:
//! that union is exactly a capsule, and is modelled as one. Boxes (gripper bases, fingers, the
//! body and base plate) stay boxes. A finger, which slides on a prismatic joint, is the box it
//! sweeps over its whole travel, so the check holds for any gripper opening. The table is the box
//! of `assets/table.urdf`, top at z = 0 in the robot base frame. Capsule-capsule distances are
//! computed exactly here (segment-segment, f64); any pair with a box goes to parry's exact
//! distance query (through `rapier3d`).
//!
//! **Pairs.** Every arm part against the table, against every part of the other arm and against
//! the body, and against the parts of its own arm, except
//! - a link and its parent or grandparent (neighbouring links always touch at the joint; the
//!   crude shapes of links two apart overlap at sharp joint angles that the joint between them
//!   keeps physically clear),
//! - the pieces of one hand (gripper base, fingers, and the arm's link 7 that carries them),
//! - pairs of one arm (or of an arm and the body) already touching at the home configuration
//!   (structural overlaps of the crude shapes; see [`CollisionModel::ignored_at_home`]).
//!
//! The robot's own base (`world`, `yumi_body`) is never checked against the table it stands on.
//!
//! **Contact.** A checked pose whose clearance for some pair is at most [`CONTACT_CLEARANCE`] is
//! a contact. A path may keep the contacts of its start pose until that pair separates (a
//! recovery move out of a bad state must be possible); any other contact is a collision.
//!
//! **No tunnelling, by construction.** The path is the start pose followed by the setpoints,
//! joined linearly in joint space (the setpoints are 4 ms apart, so this is the commanded motion
//! to well under a micrometre). A point of a part mounted after joint `j` moves at most
//! `R_j |dq_j|` for a joint change `dq_j`, where `R_j` is a configuration-independent bound on
//! its distance from joint `j`'s axis (the lengths of the fixed joint offsets from joint `j` to
//! the part's link plus the part's bounding-sphere reach, by the triangle inequality); over a
//! stretch of path every point of the part moves at most `sum_j R_j * (travel of joint j)`. For
//! two parts the sum of both bounds (for two parts of one arm, only the joints between them)
//! bounds how much their clearance can shrink. So after measuring clearance `d` at path
//! parameter `s`, the pair cannot come closer than `CONTACT_CLEARANCE / 2` before the path
//! parameter at which that bound reaches `d - CONTACT_CLEARANCE / 2`, and the next check of the
//! pair is scheduled there (or at the last setpoint before it, so that checks of many pairs share
//! one forward kinematics). Every pair is therefore known to keep at least
//! `CONTACT_CLEARANCE / 2` over the whole continuous path, whatever the speed, and a far pair
//! is tested a handful of times per primitive rather than at every setpoint. While a pair is
//! far apart its clearance is taken from its bounding spheres (a lower bound, so still safe);
//! the exact distance is computed only when the spheres come within [`BROAD_PHASE_MARGIN`].

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use k::nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rapier3d::math::{Pose, Rotation, Vector};
use rapier3d::parry::query;
use rapier3d::parry::shape::{Capsule, Cuboid, Shape};

use crate::kinematics::{Kinematics, Side};
use crate::limits::{robot_home, ARM_DOFS, ROBOT_DOFS};

/// Clearance (m) at or below which a checked pose counts as a contact. Every pair keeps at least
/// half of it over the whole path (see the module docs).
pub const CONTACT_CLEARANCE: f64 = 0.001;

/// Bounding-sphere gap (m) above which that gap is used as the pair's clearance instead of the
/// exact distance (a lower bound: scheduling stays conservative).
pub const BROAD_PHASE_MARGIN: f64 = 0.03;

/// Half extents (m) of the table box, robot base frame (`assets/table.urdf`).
pub const TABLE_HALF_EXTENTS: [f64; 3] = [0.7, 0.8, 0.02];
/// Centre of the table box, metres.
pub const TABLE_CENTRE: [f64; 3] = [0.3, 0.0, -0.02];

/// Where a part is fixed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Mount {
    /// The robot base (`world`, `yumi_body`): fixed in the world.
    Static,
    /// Carried by `joint` (0-based chain index) of an arm.
    Arm { side: Side, joint: usize },
}

/// A shape in its link frame.
#[derive(Debug, Clone, Copy)]
enum Geometry {
    /// Segment `a`-`b` swept by a ball of `radius` (a ball when `a == b`).
    Capsule {
        a: Point3<f64>,
        b: Point3<f64>,
        radius: f64,
    },
    /// Box with its pose in the link frame and half extents.
    Cuboid {
        pose: Isometry3<f64>,
        half: Vector3<f64>,
    },
}

#[derive(Debug, Clone)]
struct Part {
    /// URDF link name.
    link: String,
    mount: Mount,
    /// The link frame in the mount frame (the frame after the mount joint's rotation, or the
    /// world for static parts).
    offset: Isometry3<f64>,
    geometry: Geometry,
    /// Bounding sphere in the link frame: centre and radius.
    sphere: (Point3<f64>, f64),
    /// Per joint of its arm: bound on the distance of any point of the part from that joint's
    /// axis (0 for joints after the mount joint), metres.
    reach: [f64; ARM_DOFS],
}

/// The second member of a pair.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Other {
    Part(usize),
    Table,
}

#[derive(Debug, Clone)]
struct Pair {
    a: usize,
    b: Other,
    /// Per joint of the 14: how much a unit of that joint's travel can shrink the clearance.
    weights: [f64; ROBOT_DOFS],
    /// Parts of different arms.
    cross: bool,
}

/// A collision found on a path.
#[derive(Debug, Clone, PartialEq)]
pub struct Hit {
    /// First body (a link name).
    pub a: String,
    /// Second body (a link name or `table`).
    pub b: String,
    /// Index of the setpoint at (or just after) the colliding pose.
    pub setpoint: usize,
}

impl std::fmt::Display for Hit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "`{}` would hit `{}` at setpoint {}",
            self.a, self.b, self.setpoint
        )
    }
}

/// How much work a path check did (for the benchmark and tests).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CheckStats {
    /// Poses on the path (start and setpoints).
    pub poses: usize,
    /// Pair evaluations.
    pub evaluations: usize,
    /// Of those, exact distance queries (the rest were settled by bounding spheres).
    pub exact: usize,
    /// Arm forward-kinematics evaluations (one arm at one pose).
    pub fk: usize,
}

/// Collision geometry of the robot and the table, and the pairs to check.
#[derive(Clone)]
pub struct CollisionModel {
    arms: [crate::kinematics::ArmChain; 2],
    parts: Vec<Part>,
    pairs: Vec<Pair>,
    table: Isometry3<f64>,
    table_half: Vector3<f64>,
    ignored_at_home: usize,
    ignored: Vec<(String, String)>,
}

impl std::fmt::Debug for CollisionModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CollisionModel")
            .field("parts", &self.parts.len())
            .field("pairs", &self.pairs.len())
            .field("ignored_at_home", &self.ignored_at_home)
            .finish()
    }
}

fn side_index(side: Side) -> usize {
    match side {
        Side::Left => 0,
        Side::Right => 1,
    }
}

/// Whether the link is part of the hand (gripper base, fingers, or link 7 that carries it).
fn is_hand(name: &str) -> bool {
    name.starts_with("gripper_") || name.starts_with("yumi_link_7")
}

/// The link shapes of `link` in its own frame. A cylinder capped by two spheres of its radius is
/// one capsule; a lone cylinder becomes the capsule over it (slightly conservative).
fn link_geometries(link: &k::link::Link<f64>) -> Vec<Geometry> {
    let mut cylinders = Vec::new();
    let mut spheres = Vec::new();
    let mut out = Vec::new();
    for c in &link.collisions {
        let origin = *c.origin();
        match c.geometry {
            k::link::Geometry::Cylinder { radius, length }
            | k::link::Geometry::Capsule { radius, length } => {
                let a = origin * Point3::new(0.0, 0.0, -length / 2.0);
                let b = origin * Point3::new(0.0, 0.0, length / 2.0);
                cylinders.push((a, b, radius));
            }
            k::link::Geometry::Sphere { radius } => {
                spheres.push((origin * Point3::origin(), radius));
            }
            k::link::Geometry::Box {
                depth,
                width,
                height,
            } => out.push(Geometry::Cuboid {
                pose: origin,
                half: Vector3::new(depth / 2.0, width / 2.0, height / 2.0),
            }),
            k::link::Geometry::Mesh { .. } => {}
        }
    }
    for (a, b, mut radius) in cylinders {
        // End spheres of the same radius are (up to the file's rounding of the cylinder's
        // orientation) the capsule's caps: drop them, and widen the capsule by the rounding so
        // it still contains them.
        let r0 = radius;
        spheres.retain(|(c, r)| {
            let off = (c - a).norm().min((c - b).norm());
            let cap = (*r - r0).abs() < 1e-9 && off < 1e-4;
            if cap {
                radius = radius.max(r0 + off);
            }
            !cap
        });
        out.push(Geometry::Capsule { a, b, radius });
    }
    for (c, radius) in spheres {
        out.push(Geometry::Capsule { a: c, b: c, radius });
    }
    out
}

/// `geometry` swept along `axis` over `[lo, hi]` (a prismatic joint's travel), conservatively.
fn swept(geometry: Geometry, axis: Vector3<f64>, lo: f64, hi: f64) -> Geometry {
    let mid = axis * ((lo + hi) / 2.0);
    let half_travel = (hi - lo).abs() / 2.0;
    match geometry {
        Geometry::Capsule { a, b, radius } => Geometry::Capsule {
            a: a + mid,
            b: b + mid,
            radius: radius + half_travel,
        },
        Geometry::Cuboid { pose, half } => {
            // Minkowski sum of the box and the travel segment, bounded by a box of the same
            // orientation (exact when the axis is along a box axis, as for the fingers).
            let local = pose.rotation.inverse() * axis;
            Geometry::Cuboid {
                pose: Isometry3::from_parts(
                    Translation3::from(pose.translation.vector + mid),
                    pose.rotation,
                ),
                half: half + local.abs() * half_travel,
            }
        }
    }
}

fn transformed(geometry: Geometry, by: &Isometry3<f64>) -> Geometry {
    match geometry {
        Geometry::Capsule { a, b, radius } => Geometry::Capsule {
            a: by * a,
            b: by * b,
            radius,
        },
        Geometry::Cuboid { pose, half } => Geometry::Cuboid {
            pose: by * pose,
            half,
        },
    }
}

fn bounding_sphere(geometry: &Geometry) -> (Point3<f64>, f64) {
    match *geometry {
        Geometry::Capsule { a, b, radius } => (
            Point3::from((a.coords + b.coords) / 2.0),
            (b - a).norm() / 2.0 + radius,
        ),
        Geometry::Cuboid { pose, half } => (pose * Point3::origin(), half.norm()),
    }
}

/// Closest distance between segments `p1`-`q1` and `p2`-`q2` (Ericson, Real-Time Collision
/// Detection, 5.1.9).
fn segment_distance(p1: Point3<f64>, q1: Point3<f64>, p2: Point3<f64>, q2: Point3<f64>) -> f64 {
    let d1 = q1 - p1;
    let d2 = q2 - p2;
    let r = p1 - p2;
    let a = d1.norm_squared();
    let e = d2.norm_squared();
    let f = d2.dot(&r);
    const EPS: f64 = 1e-18;
    let (s, t);
    if a <= EPS && e <= EPS {
        return r.norm();
    }
    if a <= EPS {
        s = 0.0;
        t = (f / e).clamp(0.0, 1.0);
    } else {
        let c = d1.dot(&r);
        if e <= EPS {
            t = 0.0;
            s = (-c / a).clamp(0.0, 1.0);
        } else {
            let b = d1.dot(&d2);
            let denom = a * e - b * b;
            let mut s0 = if denom > EPS {
                ((b * f - c * e) / denom).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let mut t0 = (b * s0 + f) / e;
            if t0 < 0.0 {
                t0 = 0.0;
                s0 = (-c / a).clamp(0.0, 1.0);
            } else if t0 > 1.0 {
                t0 = 1.0;
                s0 = ((b - c) / a).clamp(0.0, 1.0);
            }
            s = s0;
            t = t0;
        }
    }
    ((p1 + d1 * s) - (p2 + d2 * t)).norm()
}

fn to_pose(iso: &Isometry3<f64>) -> Pose {
    let t = iso.translation.vector;
    let q = iso.rotation.coords;
    Pose::from_parts(
        Vector::new(t.x as f32, t.y as f32, t.z as f32),
        Rotation::from_xyzw(q.x as f32, q.y as f32, q.z as f32, q.w as f32).normalize(),
    )
}

fn to_vector(p: &Point3<f64>) -> Vector {
    Vector::new(p.x as f32, p.y as f32, p.z as f32)
}

/// Exact distance between two placed geometries (0 when they overlap).
fn distance(a: &Geometry, b: &Geometry) -> f64 {
    match (a, b) {
        (
            Geometry::Capsule {
                a: a1,
                b: b1,
                radius: r1,
            },
            Geometry::Capsule {
                a: a2,
                b: b2,
                radius: r2,
            },
        ) => (segment_distance(*a1, *b1, *a2, *b2) - r1 - r2).max(0.0),
        _ => {
            let shape = |g: &Geometry| -> (Pose, ParryShape) {
                match g {
                    Geometry::Capsule { a, b, radius } => (
                        Pose::IDENTITY,
                        ParryShape::Capsule(Capsule::new(
                            to_vector(a),
                            to_vector(b),
                            *radius as f32,
                        )),
                    ),
                    Geometry::Cuboid { pose, half } => (
                        to_pose(pose),
                        ParryShape::Cuboid(Cuboid::new(Vector::new(
                            half.x as f32,
                            half.y as f32,
                            half.z as f32,
                        ))),
                    ),
                }
            };
            let (pa, sa) = shape(a);
            let (pb, sb) = shape(b);
            // Unsupported pairs cannot occur (capsules and cuboids); treat one as a contact.
            query::distance(&pa, sa.as_shape(), &pb, sb.as_shape())
                .map_or(0.0, |d| f64::from(d.distance))
        }
    }
}

enum ParryShape {
    Capsule(Capsule),
    Cuboid(Cuboid),
}

impl ParryShape {
    fn as_shape(&self) -> &dyn Shape {
        match self {
            ParryShape::Capsule(c) => c,
            ParryShape::Cuboid(c) => c,
        }
    }
}

/// Distance from a point to an axis-aligned box around `centre` with `half` extents.
fn point_box_distance(p: &Point3<f64>, centre: &Point3<f64>, half: &Vector3<f64>) -> f64 {
    let d = (p - centre).abs() - half;
    d.map(|v| v.max(0.0)).norm()
}

/// Arm frames at one pose, computed on demand.
struct Frames {
    q: [f64; ROBOT_DOFS],
    arms: [Option<[Isometry3<f64>; ARM_DOFS]>; 2],
    fk: usize,
}

impl Frames {
    fn new(q: [f64; ROBOT_DOFS]) -> Self {
        Self {
            q,
            arms: [None, None],
            fk: 0,
        }
    }

    fn frame(&mut self, model: &CollisionModel, side: Side, joint: usize) -> Isometry3<f64> {
        let i = side_index(side);
        if self.arms[i].is_none() {
            let o = side.offset();
            self.arms[i] = Some(model.arms[i].frames(&self.q[o..o + ARM_DOFS]));
            self.fk += 1;
        }
        self.arms[i].as_ref().expect("just computed")[joint]
    }
}

/// Scheduling key: path parameter, then pair index.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Due(f64, usize);

impl Eq for Due {}

impl PartialOrd for Due {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

impl Ord for Due {
    fn cmp(&self, other: &Self) -> Ordering {
        // Reversed: BinaryHeap is a max-heap, the earliest check must come first.
        other.0.total_cmp(&self.0).then(other.1.cmp(&self.1))
    }
}

impl CollisionModel {
    /// The model of `kinematics`' links and the table (see the module docs for the pairs).
    pub fn new(kinematics: &Kinematics) -> Self {
        let arms = [
            kinematics.arm_chain(Side::Left).clone(),
            kinematics.arm_chain(Side::Right).clone(),
        ];
        // Revolute joints of the arms by name: (side, chain index).
        let mut revolute = std::collections::HashMap::new();
        for side in Side::BOTH {
            let tcp = format!("gripper_{}_tcp", side.letter());
            if let Some(end) = kinematics.chain().find_link(&tcp) {
                let serial = k::SerialChain::from_end(end);
                let mut index = 0;
                for node in serial.iter() {
                    let joint = node.joint();
                    if matches!(joint.joint_type, k::JointType::Rotational { .. }) {
                        revolute.insert(joint.name.clone(), (side, index));
                        index += 1;
                    }
                }
            }
        }
        // Link frame relative to its mount, walking up through fixed and prismatic joints (at
        // their lower limit; the sweep over their travel is added to the shapes).
        let mut parts = Vec::new();
        let mut parent_of = std::collections::HashMap::new();
        for node in kinematics.chain().iter() {
            // The parent first: a node's link guard holds the node's lock.
            let parent_link = node
                .parent()
                .and_then(|p| p.link().as_ref().map(|l| l.name.clone()));
            let (link_name, mut geometries) = {
                let link = node.link();
                let Some(link) = link.as_ref() else { continue };
                (link.name.clone(), link_geometries(link))
            };
            parent_of.insert(link_name.clone(), parent_link);
            if geometries.is_empty() {
                continue;
            }
            let mut offset = Isometry3::identity();
            let mut mount = Mount::Static;
            let mut current = Some(node.clone());
            while let Some(n) = current {
                let joint = n.joint();
                if let Some(&(side, index)) = revolute.get(&joint.name) {
                    mount = Mount::Arm { side, joint: index };
                    break;
                }
                match joint.joint_type {
                    k::JointType::Linear { axis } => {
                        let (lo, hi) = joint.limits.as_ref().map_or((0.0, 0.0), |l| (l.min, l.max));
                        let at_lo = Isometry3::from_parts(
                            Translation3::from(axis.into_inner() * lo),
                            UnitQuaternion::identity(),
                        );
                        // Sweep in the link frame of this node, then carry on up.
                        let inverse = offset.inverse();
                        geometries = geometries
                            .into_iter()
                            .map(|g| {
                                let in_node = transformed(g, &offset);
                                let s = swept(in_node, axis.into_inner(), 0.0, hi - lo);
                                transformed(s, &inverse)
                            })
                            .collect();
                        offset = joint.origin() * at_lo * offset;
                    }
                    _ => offset = joint.origin() * offset,
                }
                drop(joint);
                current = n.parent();
            }
            for geometry in geometries {
                // Bounding sphere in the link frame; its reach is measured in the mount frame.
                let sphere = bounding_sphere(&geometry);
                let mut reach = [0.0; ARM_DOFS];
                if let Mount::Arm { side, joint } = mount {
                    // Distance from joint j's origin to any point of the part, bounded by the
                    // fixed offsets in between (triangle inequality).
                    let chain = &arms[side_index(side)];
                    let mut along = (offset * sphere.0).coords.norm() + sphere.1;
                    for j in (0..=joint).rev() {
                        reach[j] = along;
                        along += chain.joint_offset(j).translation.vector.norm();
                    }
                }
                parts.push(Part {
                    link: link_name.clone(),
                    mount,
                    offset,
                    geometry,
                    sphere,
                    reach,
                });
            }
        }
        let parent = |name: &str| -> Option<String> { parent_of.get(name).cloned().flatten() };
        let related = |a: &str, b: &str| -> bool {
            let pa = parent(a);
            let pb = parent(b);
            pa.as_deref() == Some(b)
                || pb.as_deref() == Some(a)
                || pa.as_deref().and_then(parent).as_deref() == Some(b)
                || pb.as_deref().and_then(parent).as_deref() == Some(a)
        };
        let mut pairs = Vec::new();
        for i in 0..parts.len() {
            if let Mount::Arm { side, .. } = parts[i].mount {
                let mut weights = [0.0; ROBOT_DOFS];
                let o = side.offset();
                weights[o..o + ARM_DOFS].copy_from_slice(&parts[i].reach);
                pairs.push(Pair {
                    a: i,
                    b: Other::Table,
                    weights,
                    cross: false,
                });
            }
            for j in (i + 1)..parts.len() {
                let (a, b) = (&parts[i], &parts[j]);
                if a.link == b.link || related(&a.link, &b.link) {
                    continue;
                }
                let mut weights = [0.0; ROBOT_DOFS];
                let cross = match (a.mount, b.mount) {
                    (Mount::Static, Mount::Static) => continue,
                    (
                        Mount::Arm {
                            side: sa,
                            joint: ja,
                        },
                        Mount::Arm {
                            side: sb,
                            joint: jb,
                        },
                    ) if sa == sb => {
                        if is_hand(&a.link) && is_hand(&b.link) {
                            continue;
                        }
                        // One arm: only the joints between the two parts change their
                        // relative pose; the later part's reach from those joints bounds it.
                        let (outer, lo, hi) = if ja < jb { (b, ja, jb) } else { (a, jb, ja) };
                        let o = sa.offset();
                        weights[o + lo + 1..=o + hi].copy_from_slice(&outer.reach[lo + 1..=hi]);
                        false
                    }
                    (ma, mb) => {
                        for (m, part) in [(ma, a), (mb, b)] {
                            if let Mount::Arm { side, .. } = m {
                                let o = side.offset();
                                for k in 0..ARM_DOFS {
                                    weights[o + k] += part.reach[k];
                                }
                            }
                        }
                        matches!((ma, mb), (Mount::Arm { .. }, Mount::Arm { .. }))
                    }
                };
                pairs.push(Pair {
                    a: i,
                    b: Other::Part(j),
                    weights,
                    cross,
                });
            }
        }
        let mut model = Self {
            arms,
            parts,
            pairs,
            table: Isometry3::translation(TABLE_CENTRE[0], TABLE_CENTRE[1], TABLE_CENTRE[2]),
            table_half: Vector3::new(
                TABLE_HALF_EXTENTS[0],
                TABLE_HALF_EXTENTS[1],
                TABLE_HALF_EXTENTS[2],
            ),
            ignored_at_home: 0,
            ignored: Vec::new(),
        };
        let mut frames = Frames::new(robot_home());
        let touching: Vec<bool> = (0..model.pairs.len())
            .map(|k| {
                let pair = &model.pairs[k];
                let structural = !pair.cross && pair.b != Other::Table;
                structural && model.clearance(k, &mut frames, true) <= CONTACT_CLEARANCE
            })
            .collect();
        let before = model.pairs.len();
        model.ignored = (0..before)
            .filter(|&k| touching[k])
            .map(|k| model.names(k))
            .collect();
        let mut k = 0;
        model.pairs.retain(|_| {
            k += 1;
            !touching[k - 1]
        });
        model.ignored_at_home = before - model.pairs.len();
        model
    }

    /// Number of pairs tested per pose.
    pub fn pair_count(&self) -> usize {
        self.pairs.len()
    }

    /// Pairs dropped because they touch at home (see the module docs).
    pub fn ignored_at_home(&self) -> usize {
        self.ignored_at_home
    }

    /// One line per part: link, shape and its size, for diagnostics.
    pub fn describe_parts(&self) -> Vec<String> {
        self.parts
            .iter()
            .map(|p| match p.geometry {
                Geometry::Capsule { a, b, radius } => format!(
                    "{}: capsule length {:.4} radius {:.4}",
                    p.link,
                    (b - a).norm(),
                    radius
                ),
                Geometry::Cuboid { half, .. } => format!(
                    "{}: box {:.4} x {:.4} x {:.4}",
                    p.link,
                    2.0 * half.x,
                    2.0 * half.y,
                    2.0 * half.z
                ),
            })
            .collect()
    }

    /// The names of the pairs dropped because they touch at home.
    pub fn ignored_pairs(&self) -> &[(String, String)] {
        &self.ignored
    }

    fn placed(&self, part: usize, frames: &mut Frames) -> (Geometry, Point3<f64>) {
        let p = &self.parts[part];
        let pose = match p.mount {
            Mount::Static => p.offset,
            Mount::Arm { side, joint } => frames.frame(self, side, joint) * p.offset,
        };
        (transformed(p.geometry, &pose), pose * p.sphere.0)
    }

    /// Clearance of pair `k` at `frames`' pose: exact, or (unless `exact`) the bounding-sphere
    /// lower bound when that is above [`BROAD_PHASE_MARGIN`].
    fn clearance(&self, k: usize, frames: &mut Frames, exact: bool) -> f64 {
        self.clearance_counted(k, frames, exact).0
    }

    fn clearance_counted(&self, k: usize, frames: &mut Frames, exact: bool) -> (f64, bool) {
        let pair = &self.pairs[k];
        let (ga, ca) = self.placed(pair.a, frames);
        let ra = self.parts[pair.a].sphere.1;
        match pair.b {
            Other::Table => {
                let centre = self.table * Point3::origin();
                let bound = point_box_distance(&ca, &centre, &self.table_half) - ra;
                if !exact && bound > BROAD_PHASE_MARGIN {
                    return (bound, false);
                }
                let table = Geometry::Cuboid {
                    pose: self.table,
                    half: self.table_half,
                };
                (distance(&ga, &table), true)
            }
            Other::Part(j) => {
                let (gb, cb) = self.placed(j, frames);
                let bound = (ca - cb).norm() - ra - self.parts[j].sphere.1;
                if !exact && bound > BROAD_PHASE_MARGIN {
                    return (bound, false);
                }
                (distance(&ga, &gb), true)
            }
        }
    }

    fn names(&self, k: usize) -> (String, String) {
        let pair = &self.pairs[k];
        let b = match pair.b {
            Other::Table => "table".to_string(),
            Other::Part(j) => self.parts[j].link.clone(),
        };
        (self.parts[pair.a].link.clone(), b)
    }

    /// The first colliding pair at the 14-joint configuration `q` (left then right), if any.
    pub fn check(&self, q: &[f64]) -> Option<(String, String)> {
        self.all_contacts(q).into_iter().next()
    }

    /// Every pair in contact (clearance at most [`CONTACT_CLEARANCE`]) at `q`.
    pub fn all_contacts(&self, q: &[f64]) -> Vec<(String, String)> {
        let mut frames = Frames::new(to_array(q));
        (0..self.pairs.len())
            .filter(|&k| self.clearance(k, &mut frames, false) <= CONTACT_CLEARANCE)
            .map(|k| self.names(k))
            .collect()
    }

    /// Smallest clearance over all checked pairs at `q`, metres, with that pair's names.
    pub fn min_clearance(&self, q: &[f64]) -> (f64, String, String) {
        let mut frames = Frames::new(to_array(q));
        let (k, d) = (0..self.pairs.len())
            .map(|k| (k, self.clearance(k, &mut frames, true)))
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .expect("the model has pairs");
        let (a, b) = self.names(k);
        (d, a, b)
    }

    /// Checks the path that starts at `start` and runs through every configuration of `path`
    /// (joined linearly in joint space). Contacts present at `start` are allowed until their
    /// pair separates; everything else must keep the clearance (see the module docs).
    pub fn check_path<'a>(
        &self,
        start: &[f64],
        path: impl IntoIterator<Item = &'a [f64]>,
    ) -> Result<(), Hit> {
        self.check_path_stats(start, path).0
    }

    /// [`CollisionModel::check_path`], with the amount of work it did.
    pub fn check_path_stats<'a>(
        &self,
        start: &[f64],
        path: impl IntoIterator<Item = &'a [f64]>,
    ) -> (Result<(), Hit>, CheckStats) {
        let mut poses: Vec<[f64; ROBOT_DOFS]> = vec![to_array(start)];
        poses.extend(path.into_iter().map(to_array));
        let n = poses.len() - 1;
        // Cumulative travel of every joint along the path.
        let mut travel: Vec<[f64; ROBOT_DOFS]> = Vec::with_capacity(poses.len());
        let mut sum = [0.0; ROBOT_DOFS];
        travel.push(sum);
        for w in poses.windows(2) {
            for j in 0..ROBOT_DOFS {
                sum[j] += (w[1][j] - w[0][j]).abs();
            }
            travel.push(sum);
        }
        let bound_at = |k: usize, i: usize| -> f64 {
            let w = &self.pairs[k].weights;
            let t = &travel[i];
            let mut s = 0.0;
            for j in 0..ROBOT_DOFS {
                s += w[j] * t[j];
            }
            s
        };
        let bound = |k: usize, s: f64| -> f64 {
            let i = s.floor() as usize;
            if i >= n {
                return bound_at(k, n);
            }
            let f = s - i as f64;
            let (b0, b1) = (bound_at(k, i), bound_at(k, i + 1));
            b0 + (b1 - b0) * f
        };
        let mut stats = CheckStats {
            poses: poses.len(),
            ..CheckStats::default()
        };
        // When pair `k`, `budget` metres of clearance away from trouble at `s`, must be checked
        // next (None: never again on this path).
        let next = |k: usize, s: f64, budget: f64| -> Option<f64> {
            let target = bound(k, s) + budget;
            let first = s.floor() as usize + 1;
            if first > n || bound_at(k, n) < target {
                return None;
            }
            // Smallest i in first..=n with bound_at(k, i) >= target.
            let (mut lo, mut hi) = (first, n);
            while lo < hi {
                let mid = (lo + hi) / 2;
                if bound_at(k, mid) >= target {
                    hi = mid;
                } else {
                    lo = mid + 1;
                }
            }
            let i = lo;
            if (i - 1) as f64 > s {
                return Some((i - 1) as f64);
            }
            let (b0, b1) = (bound_at(k, i - 1), bound_at(k, i));
            let f = ((target - b0) / (b1 - b0)).clamp(0.0, 1.0);
            Some(((i - 1) as f64 + f).max(s + 1e-9))
        };
        let at = |s: f64| -> [f64; ROBOT_DOFS] {
            let i = (s.floor() as usize).min(n);
            if i >= n {
                return poses[n];
            }
            let f = s - i as f64;
            let mut q = [0.0; ROBOT_DOFS];
            for j in 0..ROBOT_DOFS {
                q[j] = poses[i][j] + (poses[i + 1][j] - poses[i][j]) * f;
            }
            q
        };
        // Contacts allowed from the start are re-checked after a little motion; every other
        // pair once its clearance, less half the contact clearance, could be used up.
        let schedule = |heap: &mut BinaryHeap<Due>, k: usize, s: f64, d: f64, allowed: bool| {
            let budget = if allowed {
                CONTACT_CLEARANCE / 2.0
            } else {
                d - CONTACT_CLEARANCE / 2.0
            };
            if let Some(s) = next(k, s, budget) {
                heap.push(Due(s, k));
            }
        };

        let mut heap = BinaryHeap::with_capacity(self.pairs.len());
        let mut allowed = Vec::with_capacity(self.pairs.len());
        let mut frames = Frames::new(poses[0]);
        for k in 0..self.pairs.len() {
            let (d, exact) = self.clearance_counted(k, &mut frames, false);
            stats.evaluations += 1;
            stats.exact += usize::from(exact);
            allowed.push(d <= CONTACT_CLEARANCE);
            schedule(&mut heap, k, 0.0, d, allowed[k]);
        }
        let mut current = 0.0;
        while let Some(Due(s, k)) = heap.pop() {
            if s != current {
                stats.fk += frames.fk;
                frames = Frames::new(at(s));
                current = s;
            }
            let (d, exact) = self.clearance_counted(k, &mut frames, false);
            stats.evaluations += 1;
            stats.exact += usize::from(exact);
            if d <= CONTACT_CLEARANCE {
                if !allowed[k] {
                    let (a, b) = self.names(k);
                    let setpoint = (s.ceil() as usize).max(1) - 1;
                    stats.fk += frames.fk;
                    return (Err(Hit { a, b, setpoint }), stats);
                }
            } else {
                allowed[k] = false;
            }
            schedule(&mut heap, k, s, d, allowed[k]);
        }
        stats.fk += frames.fk;
        (Ok(()), stats)
    }
}

fn to_array(q: &[f64]) -> [f64; ROBOT_DOFS] {
    let mut a = [0.0; ROBOT_DOFS];
    let n = q.len().min(ROBOT_DOFS);
    a[..n].copy_from_slice(&q[..n]);
    a
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn segment_distance_matches_simple_cases() {
        let p = |x, y, z| Point3::new(x, y, z);
        // Parallel, offset by 1.
        let d = segment_distance(p(0., 0., 0.), p(1., 0., 0.), p(0., 1., 0.), p(1., 1., 0.));
        assert!((d - 1.0).abs() < 1e-12);
        // Crossing at right angles, 0.5 apart in z.
        let d = segment_distance(
            p(-1., 0., 0.),
            p(1., 0., 0.),
            p(0., -1., 0.5),
            p(0., 1., 0.5),
        );
        assert!((d - 0.5).abs() < 1e-12);
        // End to end.
        let d = segment_distance(p(0., 0., 0.), p(1., 0., 0.), p(3., 0., 0.), p(4., 0., 0.));
        assert!((d - 2.0).abs() < 1e-12);
        // Degenerate (points).
        let d = segment_distance(p(0., 0., 0.), p(0., 0., 0.), p(0., 3., 4.), p(0., 3., 4.));
        assert!((d - 5.0).abs() < 1e-12);
    }

    #[test]
    fn most_pairs_are_checked_and_home_is_clear() {
        let kin = Kinematics::embedded();
        let model = CollisionModel::new(&kin);
        assert!(model.pair_count() > 200, "{model:?}");
        // Only the wrist's structural overlap (forearm capsule and gripper box) is dropped.
        assert_eq!(model.ignored_at_home(), 2, "{:?}", model.ignored_pairs());
        for (a, b) in model.ignored_pairs() {
            assert!(
                a.starts_with("yumi_link_5_") && b.starts_with("gripper_"),
                "{a} {b}"
            );
        }
        assert!(model.all_contacts(&robot_home()).is_empty());
    }

    /// The left arm's joints with its tool top-down at `(x, y, z)`.
    fn left_at(kin: &Kinematics, x: f64, y: f64, z: f64) -> [f64; ROBOT_DOFS] {
        let target = crate::kinematics::pose_from([x, y, z], [1.0, 0.0, 0.0, 0.0]);
        let mut q = robot_home();
        let left = kin
            .ik(Side::Left, &target, &crate::limits::LEFT_HOME)
            .expect("reachable");
        q[..ARM_DOFS].copy_from_slice(&left);
        q
    }

    #[test]
    fn staying_put_is_fine_and_moving_into_the_table_is_not() {
        let kin = Kinematics::embedded();
        let model = CollisionModel::new(&kin);
        let home = robot_home();
        assert!(model.check_path(&home, [home.as_slice()]).is_ok());
        let below = left_at(&kin, 0.4, 0.2, -0.03);
        let hit = model
            .check(&below)
            .expect("the fingers are below the table top");
        assert_eq!(hit.1, "table");
        // (From home, the straight joint-space sweep there first passes the hand through the
        // body.)
        assert!(model.check_path(&home, [below.as_slice()]).is_err());
        // Just above the table (the fingertips reach 3.7 mm past the tool point): clear.
        let above = left_at(&kin, 0.4, 0.2, 0.01);
        assert!(model.check(&above).is_none());
    }

    /// Conservative advancement never skips a contact: a long straight joint sweep whose middle
    /// passes through the table is caught even though its ends are clear and the sweep is one
    /// segment (no intermediate setpoints).
    #[test]
    fn a_single_long_segment_through_the_table_is_caught() {
        let kin = Kinematics::embedded();
        let model = CollisionModel::new(&kin);
        let a = left_at(&kin, 0.35, 0.25, 0.05);
        let b = left_at(&kin, 0.45, 0.1, 0.05);
        let through = left_at(&kin, 0.4, 0.18, -0.02);
        assert!(model.check(&a).is_none() && model.check(&b).is_none());
        // a -> through -> b sampled only at its three poses.
        let err = model
            .check_path(&a, [through.as_slice(), b.as_slice()])
            .unwrap_err();
        assert_eq!(err.b, "table");
        // And a coarse path over the table (same ends, a clear middle) passes.
        let over = left_at(&kin, 0.4, 0.18, 0.08);
        let (result, stats) = model.check_path_stats(&a, [over.as_slice(), b.as_slice()]);
        assert!(result.is_ok(), "{result:?}");
        // Far more arm poses evaluated than the path has: the checker samples inside segments
        // as the clearances require.
        assert!(stats.fk > 10 * stats.poses, "{stats:?}");
    }
}

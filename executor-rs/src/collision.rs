//! Collision checks of planned motions with Rapier's geometry (parry, through `rapier3d`): no
//! dynamics, no stepping, only shape-against-shape intersection tests.
//!
//! The model has one body per URDF link with collision geometry (spheres as balls, boxes as
//! cuboids, cylinders as capsules of the same length, a slightly conservative stand-in that
//! parry tests exactly), placed by the [`Kinematics`] tree, plus the table: the box of
//! `assets/table.urdf`, top at z = 0 in the robot base frame.
//!
//! Checked pairs: every arm link against the table, against every link of the other arm and
//! against the base, and against the links of its own arm, except
//! - a link and its parent (neighbouring links always touch at the joint) or grandparent (the
//!   crude shapes of links two apart overlap at sharp joint angles that the joint between them
//!   keeps physically clear, e.g. links 4 and 6 around joint 5),
//! - the links of one gripper (base, fingers) and that arm's link 7, which are one rigid piece,
//! - pairs of one arm (or of an arm and the body) already touching at the home configuration:
//!   the crude link shapes overlap there (e.g. `yumi_body` and link 2, link 5 and link 7).
//!
//! The home configuration of [`crate::limits`] folds the hands above the body with the arms
//! crossed, so with these shapes the two arms touch at home. Pairs of different arms are
//! therefore never dropped; instead [`CollisionModel::check_path`] allows the contacts present at
//! the start of a path until the pair separates, after which any contact is a collision, and
//! when the two arms touch each other at the start, it allows arm-against-arm contacts until the
//! first pose at which the arms are clear of each other (unfolding from home passes other links
//! of the other arm). Contacts with the table and within one arm are never allowed anew.
//!
//! The robot's own base (`world`, `yumi_body`) is never checked against the table it stands on.
//!
//! Sampling: [`CollisionModel::check_path`] tests every setpoint and, where two consecutive
//! setpoints differ by more than [`MAX_JOINT_STEP`] in any joint, linear joint-space samples in
//! between, so a link moves at most about 7 mm (0.01 rad at 0.7 m from the axis) from one tested
//! pose to the next; the thinnest checked shapes (finger boxes, 8 mm) cannot pass through each
//! other or through the 4 cm table unseen.

use k::nalgebra::Isometry3;
use rapier3d::math::{Pose, Rotation, Vector};
use rapier3d::parry::bounding_volume::{Aabb, BoundingVolume};
use rapier3d::parry::query;
use rapier3d::prelude::SharedShape;

use crate::kinematics::Kinematics;
use crate::limits::robot_home;

/// Largest joint change between two tested poses, radians.
pub const MAX_JOINT_STEP: f64 = 0.01;

/// Half extents (m) and centre of the table box, robot base frame (`assets/table.urdf`).
pub const TABLE_HALF_EXTENTS: [f32; 3] = [0.7, 0.8, 0.02];
/// Centre of the table box, metres.
pub const TABLE_CENTRE: [f32; 3] = [0.3, 0.0, -0.02];

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Group {
    Base,
    Left,
    Right,
}

struct Body {
    name: String,
    node: k::Node<f64>,
    group: Group,
    shapes: Vec<(Isometry3<f64>, SharedShape)>,
}

/// A collision found on a path.
#[derive(Debug, Clone, PartialEq)]
pub struct Hit {
    /// First body (a link name or `table`).
    pub a: String,
    /// Second body.
    pub b: String,
    /// Index of the setpoint at (or just before) the colliding pose.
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

/// Collision geometry of the robot and the table, and the pairs to check.
pub struct CollisionModel {
    bodies: Vec<Body>,
    /// Pairs (i, j) of body indices to test; `usize::MAX` as `j` is the table.
    pairs: Vec<(usize, usize)>,
    table: SharedShape,
    table_pose: Pose,
    ignored_at_home: usize,
}

impl std::fmt::Debug for CollisionModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CollisionModel")
            .field("bodies", &self.bodies.len())
            .field("pairs", &self.pairs.len())
            .field("ignored_at_home", &self.ignored_at_home)
            .finish()
    }
}

const TABLE: usize = usize::MAX;

fn group_of(name: &str) -> Group {
    if let Some(rest) = name.strip_prefix("gripper_") {
        return if rest.starts_with('l') {
            Group::Left
        } else {
            Group::Right
        };
    }
    if name.ends_with("_l") {
        Group::Left
    } else if name.ends_with("_r") {
        Group::Right
    } else {
        Group::Base
    }
}

/// Whether the link is part of the hand (gripper base, fingers, or link 7 that carries it).
fn is_hand(name: &str) -> bool {
    name.starts_with("gripper_") || name.starts_with("yumi_link_7")
}

fn to_pose(iso: &Isometry3<f64>) -> Pose {
    let t = iso.translation.vector;
    let q = iso.rotation.coords;
    Pose::from_parts(
        Vector::new(t.x as f32, t.y as f32, t.z as f32),
        Rotation::from_xyzw(q.x as f32, q.y as f32, q.z as f32, q.w as f32).normalize(),
    )
}

fn shape_of(geometry: &k::link::Geometry<f64>) -> Option<SharedShape> {
    match geometry {
        k::link::Geometry::Sphere { radius } => Some(SharedShape::ball(*radius as f32)),
        k::link::Geometry::Box {
            depth,
            width,
            height,
        } => Some(SharedShape::cuboid(
            (*depth / 2.0) as f32,
            (*width / 2.0) as f32,
            (*height / 2.0) as f32,
        )),
        k::link::Geometry::Cylinder { radius, length }
        | k::link::Geometry::Capsule { radius, length } => Some(SharedShape::capsule_z(
            (*length / 2.0) as f32,
            *radius as f32,
        )),
        k::link::Geometry::Mesh { .. } => None,
    }
}

/// Contacts a path may keep from its start (see [`CollisionModel::check_path`]).
struct Allowance {
    /// Per pair: in contact since the start, not yet separated.
    pairs: Vec<bool>,
    /// The arms touched each other at the start and have not yet been clear of each other.
    arms_entangled: bool,
}

struct Placed {
    aabb: Aabb,
    shapes: Vec<(Pose, SharedShape)>,
}

impl CollisionModel {
    /// The model of `kinematics`' links and the table (see the module docs for the pairs).
    pub fn new(kinematics: &Kinematics) -> Self {
        let mut bodies = Vec::new();
        for node in kinematics.chain().iter() {
            let link = node.link();
            let Some(link) = link.as_ref() else { continue };
            let shapes: Vec<_> = link
                .collisions
                .iter()
                .filter_map(|c| shape_of(&c.geometry).map(|s| (*c.origin(), s)))
                .collect();
            if shapes.is_empty() {
                continue;
            }
            bodies.push(Body {
                name: link.name.clone(),
                node: node.clone(),
                group: group_of(&link.name),
                shapes,
            });
        }
        let parent_link = |body: &Body| -> Option<String> {
            body.node
                .parent()
                .and_then(|p| p.link().as_ref().map(|l| l.name.clone()))
        };
        let parents: Vec<Option<String>> = bodies.iter().map(parent_link).collect();
        let mut candidates = Vec::new();
        for i in 0..bodies.len() {
            if bodies[i].group != Group::Base {
                candidates.push((i, TABLE));
            }
            for j in (i + 1)..bodies.len() {
                let (a, b) = (&bodies[i], &bodies[j]);
                if a.group == Group::Base && b.group == Group::Base {
                    continue;
                }
                let grandparent = |k: usize| -> Option<&str> {
                    let parent = parents[k].as_deref()?;
                    let p = bodies.iter().position(|x| x.name == parent)?;
                    parents[p].as_deref()
                };
                if parents[i].as_deref() == Some(b.name.as_str())
                    || parents[j].as_deref() == Some(a.name.as_str())
                    || grandparent(i) == Some(b.name.as_str())
                    || grandparent(j) == Some(a.name.as_str())
                {
                    continue;
                }
                if a.group == b.group && is_hand(&a.name) && is_hand(&b.name) {
                    continue;
                }
                candidates.push((i, j));
            }
        }
        let mut model = Self {
            bodies,
            pairs: candidates,
            table: SharedShape::cuboid(
                TABLE_HALF_EXTENTS[0],
                TABLE_HALF_EXTENTS[1],
                TABLE_HALF_EXTENTS[2],
            ),
            table_pose: Pose::from_translation(Vector::new(
                TABLE_CENTRE[0],
                TABLE_CENTRE[1],
                TABLE_CENTRE[2],
            )),
            ignored_at_home: 0,
        };
        let placed = model.place(kinematics, &robot_home());
        let before = model.pairs.len();
        let pairs = std::mem::take(&mut model.pairs);
        model.pairs = pairs
            .into_iter()
            .filter(|&(i, j)| {
                let one_arm = j != TABLE
                    && (model.bodies[i].group == model.bodies[j].group
                        || model.bodies[i].group == Group::Base
                        || model.bodies[j].group == Group::Base);
                !(one_arm && model.pair_hits(&placed, i, j))
            })
            .collect();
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

    fn place(&self, kinematics: &Kinematics, q: &[f64]) -> Vec<Placed> {
        kinematics.set_robot(q);
        self.bodies
            .iter()
            .map(|body| {
                let world = body
                    .node
                    .world_transform()
                    .unwrap_or_else(Isometry3::identity);
                let shapes: Vec<(Pose, SharedShape)> = body
                    .shapes
                    .iter()
                    .map(|(local, shape)| (to_pose(&(world * local)), shape.clone()))
                    .collect();
                let mut aabb = shapes[0].1.compute_aabb(&shapes[0].0);
                for (pose, shape) in &shapes[1..] {
                    aabb.merge(&shape.compute_aabb(pose));
                }
                Placed { aabb, shapes }
            })
            .collect()
    }

    fn pair_hits(&self, placed: &[Placed], i: usize, j: usize) -> bool {
        let a = &placed[i];
        if j == TABLE {
            let table_aabb = self.table.compute_aabb(&self.table_pose);
            if !a.aabb.intersects(&table_aabb) {
                return false;
            }
            return a.shapes.iter().any(|(pose, shape)| {
                query::intersection_test(
                    pose,
                    shape.as_ref(),
                    &self.table_pose,
                    self.table.as_ref(),
                )
                .map_or(true, |i| i.intersecting)
            });
        }
        let b = &placed[j];
        if !a.aabb.intersects(&b.aabb) {
            return false;
        }
        a.shapes.iter().any(|(pa, sa)| {
            b.shapes.iter().any(|(pb, sb)| {
                query::intersection_test(pa, sa.as_ref(), pb, sb.as_ref())
                    .map_or(true, |i| i.intersecting)
            })
        })
    }

    fn names(&self, (i, j): (usize, usize)) -> (String, String) {
        let b = if j == TABLE {
            "table".to_string()
        } else {
            self.bodies[j].name.clone()
        };
        (self.bodies[i].name.clone(), b)
    }

    /// The first colliding pair at the 14-joint configuration `q` (left then right), if any.
    pub fn check(&self, kinematics: &Kinematics, q: &[f64]) -> Option<(String, String)> {
        self.contacts(kinematics, q, None)
            .first()
            .map(|&k| self.names(self.pairs[k]))
    }

    /// Indices (into the pair list) of the pairs in contact at `q`; with an allowance, only the
    /// first contact that is not allowed, and the allowances of separated pairs are cleared.
    fn contacts(
        &self,
        kinematics: &Kinematics,
        q: &[f64],
        allowance: Option<&mut Allowance>,
    ) -> Vec<usize> {
        let placed = self.place(kinematics, q);
        let Some(allowance) = allowance else {
            return self
                .pairs
                .iter()
                .position(|&(i, j)| self.pair_hits(&placed, i, j))
                .into_iter()
                .collect();
        };
        let mut arms_touch = false;
        for (k, &(i, j)) in self.pairs.iter().enumerate() {
            let hits = self.pair_hits(&placed, i, j);
            let cross = self.is_cross(k);
            arms_touch |= hits && cross;
            let allowed = allowance.pairs[k] || (cross && allowance.arms_entangled);
            if hits && !allowed {
                return vec![k];
            }
            if !hits {
                allowance.pairs[k] = false;
            }
        }
        if !arms_touch {
            allowance.arms_entangled = false;
        }
        Vec::new()
    }

    fn is_cross(&self, k: usize) -> bool {
        let (i, j) = self.pairs[k];
        j != TABLE
            && matches!(
                (self.bodies[i].group, self.bodies[j].group),
                (Group::Left, Group::Right) | (Group::Right, Group::Left)
            )
    }

    /// Every pair in contact at `q` (for the start allowance and for diagnostics).
    pub fn all_contacts(&self, kinematics: &Kinematics, q: &[f64]) -> Vec<(String, String)> {
        let placed = self.place(kinematics, q);
        self.pairs
            .iter()
            .filter(|&&(i, j)| self.pair_hits(&placed, i, j))
            .map(|&p| self.names(p))
            .collect()
    }

    /// Checks every configuration of `path` after `start`, with intermediate samples where
    /// consecutive configurations differ by more than [`MAX_JOINT_STEP`]. Contacts present at
    /// `start` are allowed until their pair separates (see the module docs).
    pub fn check_path<'a>(
        &self,
        kinematics: &Kinematics,
        start: &[f64],
        path: impl IntoIterator<Item = &'a [f64]>,
    ) -> Result<(), Hit> {
        let hit = |pair: (String, String), setpoint: usize| Hit {
            a: pair.0,
            b: pair.1,
            setpoint,
        };
        let placed = self.place(kinematics, start);
        let pairs: Vec<bool> = self
            .pairs
            .iter()
            .map(|&(i, j)| self.pair_hits(&placed, i, j))
            .collect();
        let arms_entangled = pairs
            .iter()
            .enumerate()
            .any(|(k, &h)| h && self.is_cross(k));
        let mut allowed = Allowance {
            pairs,
            arms_entangled,
        };
        let mut previous = start.to_vec();
        let mut sample = vec![0.0; start.len()];
        for (index, q) in path.into_iter().enumerate() {
            let largest = previous
                .iter()
                .zip(q)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            let steps = (largest / MAX_JOINT_STEP).ceil().max(1.0) as usize;
            for s in 1..=steps {
                let f = s as f64 / steps as f64;
                for (k, value) in sample.iter_mut().enumerate() {
                    *value = previous[k] + (q[k] - previous[k]) * f;
                }
                if let Some(&k) = self
                    .contacts(kinematics, &sample, Some(&mut allowed))
                    .first()
                {
                    return Err(hit(self.names(self.pairs[k]), index));
                }
            }
            previous.copy_from_slice(q);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn most_pairs_are_checked_and_home_touches_only_between_the_arms() {
        let kin = Kinematics::embedded();
        let model = CollisionModel::new(&kin);
        assert!(model.pair_count() > 150, "{model:?}");
        assert!(model.ignored_at_home() < 12, "{model:?}");
        for (a, b) in model.all_contacts(&kin, &robot_home()) {
            assert_ne!(group_of(&a), group_of(&b), "{a} - {b}");
            assert_ne!(b, "table");
        }
    }

    #[test]
    fn a_path_may_leave_its_start_contacts_but_not_make_new_ones() {
        let kin = Kinematics::embedded();
        let model = CollisionModel::new(&kin);
        let home = robot_home();
        // Staying at home: the start contacts stay allowed.
        assert!(model.check_path(&kin, &home, [home.as_slice()]).is_ok());
        // Into the table: a new contact.
        let mut q = home;
        q[1] = 0.7;
        q[3] = 1.3;
        assert!(model.check_path(&kin, &home, [q.as_slice()]).is_err());
    }

    #[test]
    fn an_arm_through_the_table_collides() {
        let kin = Kinematics::embedded();
        let model = CollisionModel::new(&kin);
        let mut q = robot_home();
        // Shoulder pitched fully down and forward: the hand goes below the table top.
        q[1] = 0.7;
        q[3] = 1.3;
        assert!(model.check(&kin, &q).is_some());
    }
}

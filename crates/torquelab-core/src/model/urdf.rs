//! Serial chains from URDF (parsed with urdf-rs). Fixed joints, and joints the
//! caller locks at a value, are merged into the body they hang from; what
//! remains must be a single chain of revolute, continuous or prismatic joints.
//! Branched trees and closed loops are refused with a message saying where.
//! A joint's `<dynamics damping friction>` becomes its viscous and Coulomb friction.

use std::collections::{BTreeMap, HashMap, HashSet, VecDeque};
use std::sync::{Arc, Mutex};

use nalgebra::{Matrix3, Rotation3, Vector3};

use super::serial::{Friction, GeneralJoint, JointKind, SerialChain};

/// A rigid transform (rotation, translation).
#[derive(Clone, Copy)]
struct Pose {
    r: Rotation3<f64>,
    t: Vector3<f64>,
}

impl Pose {
    fn identity() -> Self {
        Self { r: Rotation3::identity(), t: Vector3::zeros() }
    }
    fn from_urdf(p: &urdf_rs::Pose) -> Self {
        Self {
            r: Rotation3::from_euler_angles(p.rpy[0], p.rpy[1], p.rpy[2]),
            t: Vector3::new(p.xyz[0], p.xyz[1], p.xyz[2]),
        }
    }
    fn then(&self, other: &Pose) -> Pose {
        Pose { r: self.r * other.r, t: self.t + self.r * other.t }
    }
}

/// Mass properties being accumulated for one body.
#[derive(Clone, Copy)]
struct Body {
    mass: f64,
    com: Vector3<f64>,
    inertia: Matrix3<f64>,
}

impl Body {
    fn empty() -> Self {
        Self { mass: 0.0, com: Vector3::zeros(), inertia: Matrix3::zeros() }
    }

    /// Adds a link's inertial, given the link frame's pose in the body frame.
    fn add(&mut self, link: &urdf_rs::Link, pose: &Pose) {
        let inertial = &link.inertial;
        let m = inertial.mass.value;
        let local = Pose::from_urdf(&inertial.origin);
        let frame = pose.then(&local);
        let i = &inertial.inertia;
        let tensor = Matrix3::new(i.ixx, i.ixy, i.ixz, i.ixy, i.iyy, i.iyz, i.ixz, i.iyz, i.izz);
        if m == 0.0 && tensor == Matrix3::zeros() {
            return;
        }
        let tensor = frame.r.matrix() * tensor * frame.r.matrix().transpose();
        let total = self.mass + m;
        // A massless link may still publish an inertia (about an axis it spins on).
        let com = if total > 0.0 { (self.com * self.mass + frame.t * m) / total } else { self.com };
        let shift = |mass: f64, r: Vector3<f64>| mass * (Matrix3::identity() * r.dot(&r) - r * r.transpose());
        self.inertia = self.inertia + shift(self.mass, self.com - com) + tensor + shift(m, frame.t - com);
        self.mass = total;
        self.com = com;
    }
}

/// How many parsed URDF documents [`chain_from_urdf`] keeps (their text and their chain).
pub const PARSED_URDF_KEPT: usize = 8;

/// One parsed document: what it was parsed from, and what came of it.
struct Parsed {
    text: String,
    locked: BTreeMap<String, f64>,
    gravity: [u64; 3],
    chain: Result<SerialChain, String>,
}

/// The last [`PARSED_URDF_KEPT`] documents parsed, oldest first.
static PARSED: Mutex<VecDeque<Arc<Parsed>>> = Mutex::new(VecDeque::new());

/// The chain described by `text`, with `locked` joints held at their values.
///
/// Validating and building one run asks for its arms' chains several times (the joint count,
/// the checks, the nominal model, the plant), and every run of a study of a URDF arm asks for
/// the same ones: the last [`PARSED_URDF_KEPT`] answers are kept, keyed by the whole text, the
/// locked joints and the gravity's bits, so that a document is parsed once. The answer is the
/// parse's, whether it comes from the parse or from what was kept.
pub fn chain_from_urdf(
    text: &str,
    locked: &BTreeMap<String, f64>,
    gravity: [f64; 3],
) -> Result<SerialChain, String> {
    let gravity_bits = gravity.map(f64::to_bits);
    let kept = |p: &&Arc<Parsed>| p.gravity == gravity_bits && p.text == text && &p.locked == locked;
    let parsed = PARSED.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    if let Some(hit) = parsed.iter().find(kept).cloned() {
        return hit.chain.clone();
    }
    drop(parsed);
    let chain = parse_chain(text, locked, gravity);
    let mut parsed = PARSED.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    if parsed.len() >= PARSED_URDF_KEPT {
        parsed.pop_front();
    }
    let entry = Parsed { text: text.to_owned(), locked: locked.clone(), gravity: gravity_bits, chain };
    parsed.push_back(Arc::new(entry));
    parsed.back().expect("just pushed").chain.clone()
}

/// [`chain_from_urdf`] without what was kept: the document parsed again.
pub fn parse_chain(
    text: &str,
    locked: &BTreeMap<String, f64>,
    gravity: [f64; 3],
) -> Result<SerialChain, String> {
    let robot = urdf_rs::read_from_string(text).map_err(|e| format!("not a readable URDF: {e}"))?;
    let links: HashMap<&str, &urdf_rs::Link> = robot.links.iter().map(|l| (l.name.as_str(), l)).collect();
    let mut children: HashMap<&str, Vec<&urdf_rs::Joint>> = HashMap::new();
    let mut parent_of: HashMap<&str, &str> = HashMap::new();
    for j in &robot.joints {
        if let Some(other) = parent_of.insert(j.child.link.as_str(), j.name.as_str()) {
            return Err(format!(
                "link {:?} is the child of two joints ({other:?} and {:?}): a closed loop",
                j.child.link, j.name
            ));
        }
        children.entry(j.parent.link.as_str()).or_default().push(j);
    }
    let known: HashSet<&str> = robot.joints.iter().map(|j| j.name.as_str()).collect();
    if let Some(name) = locked.keys().find(|k| !known.contains(k.as_str())) {
        return Err(format!("locked joint {name:?} is not in the URDF"));
    }
    let roots: Vec<&str> =
        robot.links.iter().map(|l| l.name.as_str()).filter(|l| !parent_of.contains_key(l)).collect();
    let [root] = roots.as_slice() else {
        return Err(format!("a URDF needs exactly one root link, found {roots:?}"));
    };
    let mut joints = Vec::new();
    // The root body is fixed to the world: its mass does not matter.
    let mut pending: Option<(&urdf_rs::Joint, Pose)> = None;
    let mut body_root = *root;
    loop {
        let mut body = Body::empty();
        let mut movable = Vec::new();
        collect(body_root, &Pose::identity(), &links, &children, locked, &mut body, &mut movable)?;
        if let Some((joint, pre)) = pending.take() {
            let kind = match joint.joint_type {
                urdf_rs::JointType::Prismatic => JointKind::Prismatic,
                _ => JointKind::Revolute,
            };
            let axis = Vector3::new(joint.axis.xyz[0], joint.axis.xyz[1], joint.axis.xyz[2]);
            if axis.norm() == 0.0 {
                return Err(format!("joint {:?} has a zero axis", joint.name));
            }
            joints.push(GeneralJoint {
                kind,
                rotation: pre.r,
                translation: pre.t,
                axis,
                mass: body.mass,
                com: body.com,
                inertia: body.inertia,
                friction: joint.dynamics.as_ref().map_or_else(Friction::default, |d| Friction {
                    viscous: d.damping,
                    coulomb_positive: d.friction,
                    coulomb_negative: -d.friction,
                }),
            });
        }
        match movable.as_slice() {
            [] => break,
            [(joint, pose)] => {
                pending = Some((joint, pose.then(&Pose::from_urdf(&joint.origin))));
                body_root = joint.child.link.as_str();
            }
            many => {
                let names: Vec<&str> = many.iter().map(|(j, _)| j.name.as_str()).collect();
                return Err(format!(
                    "the URDF is a branched tree: after link {body_root:?} the joints {names:?} each start a branch; \
                     lock all but one branch with `locked_joints`"
                ));
            }
        }
    }
    if joints.is_empty() {
        return Err("the URDF has no movable joint".into());
    }
    Ok(SerialChain::from_joints(joints, Vector3::from_column_slice(&gravity)))
}

/// One movable joint's body as [`with_bodies`] writes it: mass, centre of mass and inertia
/// about it (in the joint frame), and the joint's viscous and Coulomb friction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UrdfBody {
    /// kg.
    pub mass: f64,
    /// m, in the joint frame.
    pub com: Vector3<f64>,
    /// kg m^2, about the centre of mass, in the joint frame.
    pub inertia: Matrix3<f64>,
    /// N m s/rad.
    pub damping: f64,
    /// N m.
    pub friction: f64,
}

/// `text` with the body of each movable joint (in chain order) replaced by `bodies`: the
/// joint's child link (whose frame is the joint frame) gets the body's inertial, every link
/// merged into that body by fixed or locked joints loses its own, and the joint gets the
/// body's `<dynamics>`. Everything else is as the document had it, so the chain built from
/// the answer has exactly these bodies.
pub fn with_bodies(
    text: &str,
    locked: &BTreeMap<String, f64>,
    bodies: &[UrdfBody],
) -> Result<String, String> {
    let mut robot = urdf_rs::read_from_string(text).map_err(|e| format!("not a readable URDF: {e}"))?;
    let movable = |j: &urdf_rs::Joint| {
        matches!(
            j.joint_type,
            urdf_rs::JointType::Revolute | urdf_rs::JointType::Continuous | urdf_rs::JointType::Prismatic
        ) && !locked.contains_key(&j.name)
    };
    // From the root, body by body: the links merged into each, and the movable joint after it.
    let children: HashMap<String, Vec<usize>> =
        robot.joints.iter().enumerate().fold(HashMap::new(), |mut m, (i, j)| {
            m.entry(j.parent.link.clone()).or_default().push(i);
            m
        });
    let child_links: HashSet<&str> = robot.joints.iter().map(|j| j.child.link.as_str()).collect();
    let mut root = robot
        .links
        .iter()
        .map(|l| l.name.clone())
        .find(|l| !child_links.contains(l.as_str()))
        .ok_or("a URDF needs a root link")?;
    let mut k = 0;
    let mut first_body = true;
    loop {
        let (mut merged, mut next) = (vec![root.clone()], None);
        let mut at = 0;
        while at < merged.len() {
            for &j in children.get(&merged[at]).map(Vec::as_slice).unwrap_or(&[]) {
                let joint = &robot.joints[j];
                if movable(joint) {
                    next = Some(j);
                } else {
                    merged.push(joint.child.link.clone());
                }
            }
            at += 1;
        }
        if !first_body {
            let body = bodies.get(k).ok_or("fewer bodies than movable joints")?;
            for link in robot.links.iter_mut().filter(|l| merged.contains(&l.name)) {
                link.inertial = if link.name == root {
                    let i = &body.inertia;
                    urdf_rs::Inertial {
                        origin: urdf_rs::Pose {
                            xyz: urdf_rs::Vec3([body.com.x, body.com.y, body.com.z]),
                            rpy: urdf_rs::Vec3([0.0; 3]),
                        },
                        mass: urdf_rs::Mass { value: body.mass },
                        inertia: urdf_rs::Inertia {
                            ixx: i[(0, 0)],
                            ixy: i[(0, 1)],
                            ixz: i[(0, 2)],
                            iyy: i[(1, 1)],
                            iyz: i[(1, 2)],
                            izz: i[(2, 2)],
                        },
                    }
                } else {
                    urdf_rs::Inertial::default()
                };
            }
            k += 1;
        }
        first_body = false;
        let Some(j) = next else { break };
        if let Some(body) = bodies.get(k) {
            robot.joints[j].dynamics =
                Some(urdf_rs::Dynamics { damping: body.damping, friction: body.friction });
        }
        root = robot.joints[j].child.link.clone();
    }
    if k != bodies.len() {
        return Err(format!("{} bodies for {k} movable joints", bodies.len()));
    }
    urdf_rs::write_to_string(&robot).map_err(|e| format!("writing the URDF: {e}"))
}

/// Walks the links rigidly attached to `link` (at `pose` in the body frame),
/// adding their inertia to `body` and collecting the movable joints that leave them.
fn collect<'a>(
    link: &str,
    pose: &Pose,
    links: &HashMap<&str, &'a urdf_rs::Link>,
    children: &HashMap<&str, Vec<&'a urdf_rs::Joint>>,
    locked: &BTreeMap<String, f64>,
    body: &mut Body,
    movable: &mut Vec<(&'a urdf_rs::Joint, Pose)>,
) -> Result<(), String> {
    let l = links.get(link).ok_or_else(|| format!("joint refers to unknown link {link:?}"))?;
    body.add(l, pose);
    for j in children.get(link).map(Vec::as_slice).unwrap_or(&[]) {
        let origin = pose.then(&Pose::from_urdf(&j.origin));
        let axis = Vector3::new(j.axis.xyz[0], j.axis.xyz[1], j.axis.xyz[2]);
        let held = |value: f64| match j.joint_type {
            urdf_rs::JointType::Prismatic => Pose { r: Rotation3::identity(), t: axis * value },
            _ => Pose {
                r: Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(axis), value),
                t: Vector3::zeros(),
            },
        };
        match (&j.joint_type, locked.get(&j.name)) {
            (urdf_rs::JointType::Fixed, _) => {
                collect(&j.child.link, &origin, links, children, locked, body, movable)?
            }
            (
                urdf_rs::JointType::Revolute | urdf_rs::JointType::Continuous | urdf_rs::JointType::Prismatic,
                Some(value),
            ) => collect(&j.child.link, &origin.then(&held(*value)), links, children, locked, body, movable)?,
            (
                urdf_rs::JointType::Revolute | urdf_rs::JointType::Continuous | urdf_rs::JointType::Prismatic,
                None,
            ) => movable.push((j, *pose)),
            (other, _) => {
                return Err(format!(
                    "joint {:?} is {other:?}; only revolute, continuous, prismatic and fixed joints are supported",
                    j.name
                ));
            }
        }
    }
    Ok(())
}

/// The robot files of `../shared/models` (the UR5 and the Panda as published), for tests: the
/// one finder the benches and the integration tests use too.
#[cfg(test)]
#[path = "../../examples/common/shared_models.rs"]
#[allow(dead_code)]
pub(crate) mod shared_models;
#[cfg(test)]
pub(crate) use shared_models::shared_model as shared_urdf;

#[cfg(test)]
mod tests {
    use super::*;

    /// The UR5 as published, as the spec of an arm.
    fn ur5() -> crate::spec::UrdfArmSpec {
        crate::spec::UrdfArmSpec {
            urdf: shared_urdf("ur5_robot.urdf"),
            locked_joints: BTreeMap::new(),
            gravity: [0.0, 0.0, -9.81],
        }
    }

    #[test]
    fn a_kept_chain_is_the_chain_the_document_parses_to() {
        let u = ur5();
        for gravity in [[0.0, 0.0, -9.81], [0.0, -9.81, 0.0]] {
            let fresh = parse_chain(&u.urdf, &u.locked_joints, gravity).unwrap();
            let first = chain_from_urdf(&u.urdf, &u.locked_joints, gravity).unwrap();
            let again = chain_from_urdf(&u.urdf, &u.locked_joints, gravity).unwrap();
            assert_eq!(first, fresh);
            assert_eq!(again, fresh);
        }
        // The key is the whole input: another gravity, or another joint locked, is another chain.
        let down = chain_from_urdf(&u.urdf, &u.locked_joints, [0.0, 0.0, -9.81]).unwrap();
        let sideways = chain_from_urdf(&u.urdf, &u.locked_joints, [0.0, -9.81, 0.0]).unwrap();
        assert_ne!(down, sideways);
        let mut locked = u.locked_joints.clone();
        locked.insert("wrist_3_joint".into(), 0.3);
        let fewer = chain_from_urdf(&u.urdf, &locked, [0.0, 0.0, -9.81]).unwrap();
        use crate::model::Dynamics;
        assert_eq!(fewer.dof() + 1, down.dof());
    }

    #[test]
    fn a_refused_document_is_refused_the_same_way_each_time() {
        let none = BTreeMap::new();
        let fresh = parse_chain("<robot name='x'>", &none, [0.0, 0.0, -9.81]).unwrap_err();
        for _ in 0..2 {
            assert_eq!(chain_from_urdf("<robot name='x'>", &none, [0.0, 0.0, -9.81]).unwrap_err(), fresh);
        }
    }

    #[test]
    fn no_more_than_the_bound_is_kept() {
        let u = ur5();
        for k in 0..2 * PARSED_URDF_KEPT {
            let gravity = [0.0, 0.0, -9.0 - k as f64 / 100.0];
            assert_eq!(
                chain_from_urdf(&u.urdf, &u.locked_joints, gravity),
                parse_chain(&u.urdf, &u.locked_joints, gravity)
            );
            assert!(PARSED.lock().unwrap().len() <= PARSED_URDF_KEPT);
        }
    }
}

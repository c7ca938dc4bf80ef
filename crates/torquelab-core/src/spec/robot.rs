//! Robot descriptions: the controller's nominal arm and the plant's actual arm.

use serde::{Deserialize, Serialize};

use crate::model::{Arm, DhRow, SerialChain, TwoLinkPlanar};
pub use crate::model::{DhConvention, JointKind, TwoLinkParams};

/// The two arms of a run. The controller only ever sees `nominal`; the plant is
/// `actual`, optionally with a payload and time-varying parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields, default)]
pub struct RobotSpec {
    /// Model the controller uses (M0, C0, G0 of eq. 7). Default: Table 1 nominal.
    pub nominal: ArmSpec,
    /// Model of the plant (M, C, G of eq. 5). Default: Table 1 actual (every mass and inertia doubled).
    pub actual: ArmSpec,
    /// A point mass at the tip of the actual arm's last link. Default: none.
    pub payload: Option<PayloadSpec>,
    /// Time variations of the actual arm's parameters, applied in order. Default: none.
    pub variations: Vec<ParameterVariation>,
}

impl Default for RobotSpec {
    fn default() -> Self {
        Self {
            nominal: ArmSpec::TwoLinkPlanar(TwoLinkParams::paper_nominal()),
            actual: ArmSpec::TwoLinkPlanar(TwoLinkParams::paper_actual()),
            payload: None,
            variations: Vec::new(),
        }
    }
}

/// One arm model, chosen by `model`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(tag = "model", rename_all = "snake_case", deny_unknown_fields)]
pub enum ArmSpec {
    /// The paper's two-link planar elbow (Section 4, Fig. 3).
    TwoLinkPlanar(TwoLinkParams),
    /// An n-joint serial chain from a Denavit-Hartenberg table (RNEA and CRBA).
    Serial(SerialArmSpec),
    /// A serial chain from URDF text (fixed and locked joints merged).
    Urdf(UrdfArmSpec),
}

/// A robot given as URDF.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct UrdfArmSpec {
    /// The URDF document (only `<link>` inertials and `<joint>` origins and axes are used).
    pub urdf: String,
    /// Joints held at a value (rad or m) and treated as fixed, e.g. a gripper's fingers
    /// that make the tree branch. Default: none.
    #[serde(default)]
    pub locked_joints: std::collections::BTreeMap<String, f64>,
    /// Gravity in the base frame, m/s^2. Default [0, 0, -9.81].
    #[serde(default = "default_gravity_vector")]
    #[cfg_attr(feature = "openapi", schema(min_items = 3, max_items = 3))]
    #[cfg_attr(feature = "openapi", schema(value_type = Vec<crate::spec::bounds::GravityComponent>))]
    pub gravity: [f64; 3],
}

impl ArmSpec {
    /// Number of joints.
    pub fn dof(&self) -> usize {
        match self {
            ArmSpec::TwoLinkPlanar(_) => 2,
            ArmSpec::Serial(s) => s.links.len(),
            ArmSpec::Urdf(u) => {
                crate::model::chain_from_urdf(&u.urdf, &u.locked_joints, u.gravity).map_or(0, |c| {
                    use crate::model::Dynamics;
                    c.dof()
                })
            }
        }
    }

    /// Length of the model's parameter vector (the regressor's columns) for `n`
    /// joints: the elbow's five base parameters, or eleven per link of a chain.
    pub fn parameter_count(&self, n: usize) -> usize {
        match self {
            ArmSpec::TwoLinkPlanar(_) => crate::model::TWO_LINK_PARAMETERS,
            _ => crate::model::PARAMETERS_PER_LINK * n,
        }
    }
}

impl Arm {
    /// The model an arm spec describes (a validated one: a URDF that does not build is a
    /// validation problem, reported before anything is built).
    pub fn from_spec(spec: &ArmSpec) -> Self {
        match spec {
            ArmSpec::TwoLinkPlanar(p) => Arm::TwoLink(TwoLinkPlanar::new(p)),
            ArmSpec::Serial(s) => Arm::Serial(Box::new(SerialChain::new(s))),
            ArmSpec::Urdf(u) => Arm::Serial(Box::new(
                crate::model::chain_from_urdf(&u.urdf, &u.locked_joints, u.gravity)
                    .expect("a validated URDF builds"),
            )),
        }
    }
}

impl SerialChain {
    /// The chain a DH table describes.
    pub fn new(spec: &SerialArmSpec) -> Self {
        let rows: Vec<DhRow> = spec.links.iter().map(DhLink::dh_row).collect();
        SerialChain::from_dh(spec.convention, &rows, spec.gravity)
    }
}

impl DhLink {
    /// This row as the chain takes it: the link's mass and inertia scaled by `mass_scale`,
    /// the drive's rotor inertia and friction given on the motor side with the gear ratio.
    pub fn dh_row(&self) -> DhRow {
        DhRow {
            joint: self.joint,
            a: self.a,
            alpha: self.alpha,
            d: self.d,
            theta: self.theta,
            mass: self.mass * self.mass_scale,
            com: self.com,
            inertia: self.inertia.map(|i| i * self.mass_scale),
            gear_ratio: self.gear_ratio,
            motor_inertia: self.motor_inertia,
            viscous_friction: self.viscous_friction,
            coulomb_friction: self.coulomb_friction,
        }
    }
}

/// A serial arm given by a DH table with link inertias.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct SerialArmSpec {
    /// DH convention. Default standard.
    #[serde(default)]
    pub convention: DhConvention,
    /// Gravity in the base frame, m/s^2. Default [0, 0, -9.81].
    #[serde(default = "default_gravity_vector")]
    #[cfg_attr(feature = "openapi", schema(min_items = 3, max_items = 3))]
    #[cfg_attr(feature = "openapi", schema(value_type = Vec<crate::spec::bounds::GravityComponent>))]
    pub gravity: [f64; 3],
    /// The links, base to tip.
    pub links: Vec<DhLink>,
}

fn default_gravity_vector() -> [f64; 3] {
    [0.0, 0.0, -9.81]
}

/// One DH row with the link's inertial parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct DhLink {
    /// Joint type. Default revolute.
    #[serde(default)]
    pub joint: JointKind,
    /// Link length a, m.
    #[serde(default)]
    #[cfg_attr(feature = "openapi", schema(minimum = -1e3, maximum = 1e3))]
    pub a: f64,
    /// Link twist alpha, rad.
    #[serde(default)]
    pub alpha: f64,
    /// Link offset d, m (the joint variable's offset for a prismatic joint).
    #[serde(default)]
    #[cfg_attr(feature = "openapi", schema(minimum = -1e3, maximum = 1e3))]
    pub d: f64,
    /// Joint angle offset theta, rad (the joint variable's offset for a revolute joint).
    #[serde(default)]
    pub theta: f64,
    /// Link mass, kg. Setting it alone (say by a sweep pointer) leaves `inertia`
    /// as it is: another link of the same inertia tensor. For the same link made
    /// heavier or lighter, use `mass_scale`.
    #[cfg_attr(feature = "openapi", schema(minimum = 0))]
    pub mass: f64,
    /// Scales the link's mass and inertia tensor together (the same shape and
    /// centre of mass, another density): the usual reading of an uncertain link
    /// mass, and a number a sweep or Monte Carlo pointer can address. Default 1.
    #[serde(default = "one")]
    #[cfg_attr(feature = "openapi", schema(exclusive_minimum = 0))]
    pub mass_scale: f64,
    /// Centre of mass in the link frame, m.
    #[cfg_attr(feature = "openapi", schema(min_items = 3, max_items = 3))]
    #[cfg_attr(feature = "openapi", schema(value_type = Vec<crate::spec::bounds::LengthComponent>))]
    pub com: [f64; 3],
    /// Inertia about the centre of mass in the link frame, kg m^2: [Ixx, Iyy, Izz, Ixy, Ixz, Iyz].
    #[cfg_attr(feature = "openapi", schema(min_items = 6, max_items = 6))]
    #[cfg_attr(feature = "openapi", schema(value_type = Vec<crate::spec::bounds::InertiaComponent>))]
    pub inertia: [f64; 6],
    /// Motor rotor inertia Jm, kg m^2 (reflected as G^2 Jm on M_ii). Default 0.
    #[serde(default)]
    #[cfg_attr(feature = "openapi", schema(minimum = 0, maximum = 1e6))]
    pub motor_inertia: f64,
    /// Gear ratio G (its sign, a convention for the motor's direction, does not
    /// enter the dynamics). Default 1.
    #[serde(default = "one")]
    pub gear_ratio: f64,
    /// Viscous friction B measured at the motor, N m s/rad; at the joint it is
    /// G^2 B qdot (with G = 1, B is the joint's own coefficient). Default 0.
    #[serde(default)]
    #[cfg_attr(feature = "openapi", schema(minimum = 0))]
    pub viscous_friction: f64,
    /// Coulomb friction [Tc+, Tc-] measured at the motor, N m, for positive and
    /// negative joint velocity (Tc+ >= 0 >= Tc-); at the joint it is |G| Tc+ when
    /// qdot > 0, |G| Tc- when qdot < 0 and zero at rest, the Robotics Toolbox's
    /// convention. Default [0, 0].
    #[serde(default)]
    #[cfg_attr(feature = "openapi", schema(min_items = 2, max_items = 2))]
    pub coulomb_friction: [f64; 2],
}

fn one() -> f64 {
    1.0
}

impl Default for DhLink {
    /// A massless revolute link with every DH parameter zero, no motor and no friction.
    fn default() -> Self {
        Self {
            joint: JointKind::Revolute,
            a: 0.0,
            alpha: 0.0,
            d: 0.0,
            theta: 0.0,
            mass: 0.0,
            mass_scale: 1.0,
            com: [0.0; 3],
            inertia: [0.0; 6],
            motor_inertia: 0.0,
            gear_ratio: 1.0,
            viscous_friction: 0.0,
            coulomb_friction: [0.0; 2],
        }
    }
}

/// A point mass carried at the tip of the last link of the actual arm,
/// present between `attach_at` and `detach_at`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct PayloadSpec {
    /// Payload mass, kg.
    #[cfg_attr(feature = "openapi", schema(exclusive_minimum = 0, maximum = 1e5))]
    pub mass: f64,
    /// Payload moment of inertia about its own centre, kg m^2. Default 0 (a point mass).
    #[serde(default)]
    #[cfg_attr(feature = "openapi", schema(minimum = 0, maximum = 1e6))]
    pub inertia: f64,
    /// Time the payload is picked up, s. Default 0 (carried from the start).
    #[serde(default)]
    #[cfg_attr(feature = "openapi", schema(minimum = 0))]
    pub attach_at: f64,
    /// Time the payload is dropped, s. Default: never.
    #[serde(default)]
    pub detach_at: Option<f64>,
}

/// A parameter of the actual arm that may vary in time: `m1`, `m2`, `i1`, `i2`
/// for the two-link elbow, `{"link_mass": i}` for link i (from 0) of a serial arm.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum ArmParameter {
    /// Mass of link 1, kg.
    M1,
    /// Mass of link 2, kg.
    M2,
    /// Inertia of link 1, kg m^2.
    I1,
    /// Inertia of link 2, kg m^2.
    I2,
    /// Mass of link i of a serial arm, kg; its inertia tensor scales with it (same
    /// shape and centre of mass, another density).
    LinkMass(usize),
}

/// A time variation of one actual-arm parameter p with base value p0.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum ParameterVariation {
    /// p(t) = value for t >= at (p0 before).
    Step {
        /// The parameter.
        parameter: ArmParameter,
        /// Switching time, s.
        #[cfg_attr(feature = "openapi", schema(minimum = 0))]
        at: f64,
        /// New value (unit of the parameter).
        #[cfg_attr(feature = "openapi", schema(exclusive_minimum = 0))]
        value: f64,
    },
    /// p(t) = p0 + amplitude * sin(2 pi frequency t + phase). The amplitude must be
    /// smaller than p0 so the parameter stays positive.
    Sinusoid {
        /// The parameter.
        parameter: ArmParameter,
        /// Amplitude (unit of the parameter).
        amplitude: f64,
        /// Frequency, Hz.
        #[cfg_attr(feature = "openapi", schema(minimum = 0))]
        frequency: f64,
        /// Phase, rad. Default 0.
        #[serde(default)]
        phase: f64,
    },
}

impl ParameterVariation {
    /// The parameter it varies.
    pub fn parameter(&self) -> ArmParameter {
        match self {
            ParameterVariation::Step { parameter, .. } | ParameterVariation::Sinusoid { parameter, .. } => {
                *parameter
            }
        }
    }
}

impl TwoLinkParams {
    /// The value of one named parameter.
    pub fn parameter(&self, p: ArmParameter) -> f64 {
        match p {
            ArmParameter::M1 => self.m1,
            ArmParameter::M2 => self.m2,
            ArmParameter::I1 => self.i1,
            ArmParameter::I2 => self.i2,
            ArmParameter::LinkMass(_) => f64::NAN,
        }
    }

    /// Sets one named parameter.
    pub fn set_parameter(&mut self, p: ArmParameter, v: f64) {
        match p {
            ArmParameter::M1 => self.m1 = v,
            ArmParameter::M2 => self.m2 = v,
            ArmParameter::I1 => self.i1 = v,
            ArmParameter::I2 => self.i2 = v,
            ArmParameter::LinkMass(_) => {}
        }
    }
}

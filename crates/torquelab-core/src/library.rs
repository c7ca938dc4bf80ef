//! The model library: published arms, each with the source of its numbers.
//!
//! Every parameter below was typed in from the cited publication (or the
//! toolbox file that publishes it); no third-party file is copied. Tests in
//! `tests/integration/library.rs` check the PUMA 560 against the torques
//! published with its parameters and the Panda against the real Panda URDF.

use std::f64::consts::{FRAC_PI_2, FRAC_PI_4, PI};

use serde::Serialize;

use crate::spec::{ArmSpec, DhConvention, DhLink, JointKind, SerialArmSpec, TwoLinkParams};

/// One arm of the library.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct LibraryModel {
    /// Identifier, e.g. `puma560`.
    pub name: &'static str,
    /// What the arm is.
    pub title: &'static str,
    /// Where every number comes from.
    pub source: &'static str,
    /// What to know before trusting it.
    pub notes: &'static str,
    /// A representative configuration (rad or m per joint), away from singularities.
    pub home: Vec<f64>,
    /// The arm, ready to use as `robot.nominal` or `robot.actual`.
    pub arm: ArmSpec,
}

/// Every model in the library.
pub fn all() -> Vec<LibraryModel> {
    vec![paper_elbow(), puma560(), stanford_arm(), panda()]
}

/// The model called `name`.
pub fn find(name: &str) -> Option<LibraryModel> {
    all().into_iter().find(|m| m.name == name)
}

fn paper_elbow() -> LibraryModel {
    LibraryModel {
        name: "paper-elbow",
        title: "The paper's two-link planar elbow (nominal column of Table 1)",
        source: "The seed paper, Section 4 and Table 1: m = 4 kg, l = 0.5 m, I = 0.2 kg m^2, g = 10 m/s^2",
        notes: "Closed-form dynamics; the actual arm of the paper doubles every mass and inertia.",
        home: vec![0.0, 0.0],
        arm: ArmSpec::TwoLinkPlanar(TwoLinkParams::paper_nominal()),
    }
}

/// A revolute standard-DH row with a diagonal inertia [Ixx, Iyy, Izz].
struct Row {
    d: f64,
    a: f64,
    alpha: f64,
    mass: f64,
    com: [f64; 3],
    inertia: [f64; 3],
}

/// Motor data of one joint: rotor inertia Jm, gear ratio G, viscous B and
/// Coulomb [Tc+, Tc-], all measured at the motor.
struct Drive {
    jm: f64,
    gear: f64,
    b: f64,
    tc: [f64; 2],
}

fn revolute(row: Row, drive: Drive) -> DhLink {
    let [ixx, iyy, izz] = row.inertia;
    DhLink {
        joint: JointKind::Revolute,
        a: row.a,
        alpha: row.alpha,
        d: row.d,
        mass: row.mass,
        com: row.com,
        inertia: [ixx, iyy, izz, 0.0, 0.0, 0.0],
        motor_inertia: drive.jm,
        gear_ratio: drive.gear,
        viscous_friction: drive.b,
        coulomb_friction: drive.tc,
        ..DhLink::default()
    }
}

fn puma560() -> LibraryModel {
    let rows = [
        Row { d: 0.672, a: 0.0, alpha: FRAC_PI_2, mass: 0.0, com: [0.0; 3], inertia: [0.0, 0.35, 0.0] },
        Row {
            d: 0.0,
            a: 0.4318,
            alpha: 0.0,
            mass: 17.4,
            com: [-0.3638, 0.006, 0.2275],
            inertia: [0.13, 0.524, 0.539],
        },
        Row {
            d: 0.15005,
            a: 0.0203,
            alpha: -FRAC_PI_2,
            mass: 4.8,
            com: [-0.0203, -0.0141, 0.070],
            inertia: [0.066, 0.086, 0.0125],
        },
        Row {
            d: 0.4318,
            a: 0.0,
            alpha: FRAC_PI_2,
            mass: 0.82,
            com: [0.0, 0.019, 0.0],
            inertia: [1.8e-3, 1.3e-3, 1.8e-3],
        },
        Row {
            d: 0.0,
            a: 0.0,
            alpha: -FRAC_PI_2,
            mass: 0.34,
            com: [0.0; 3],
            inertia: [0.3e-3, 0.4e-3, 0.3e-3],
        },
        Row {
            d: 0.0,
            a: 0.0,
            alpha: 0.0,
            mass: 0.09,
            com: [0.0, 0.0, 0.032],
            inertia: [0.15e-3, 0.15e-3, 0.04e-3],
        },
    ];
    let drives = [
        Drive { jm: 200e-6, gear: -62.6111, b: 1.48e-3, tc: [0.395, -0.435] },
        Drive { jm: 200e-6, gear: 107.815, b: 0.817e-3, tc: [0.126, -0.071] },
        Drive { jm: 200e-6, gear: -53.7063, b: 1.38e-3, tc: [0.132, -0.105] },
        Drive { jm: 33e-6, gear: 76.0364, b: 71.2e-6, tc: [11.2e-3, -16.9e-3] },
        Drive { jm: 33e-6, gear: 71.923, b: 82.6e-6, tc: [9.26e-3, -14.5e-3] },
        Drive { jm: 33e-6, gear: 76.686, b: 36.7e-6, tc: [3.96e-3, -10.5e-3] },
    ];
    LibraryModel {
        name: "puma560",
        title: "Unimation PUMA 560, standard DH, with motor inertia, gearing and friction",
        source: "P. Corke and B. Armstrong-Helouvry, \"A search for consensus among model parameters reported for \
                 the PUMA 560 robot\", Proc. IEEE ICRA 1994, pp. 1608-1613, as tabulated in the Robotics Toolbox \
                 for Python (P. Corke, J. Haviland), roboticstoolbox/models/DH/Puma560.py",
        notes: "Link 1's mass is 0 and its inertia is given about its axis only, as published (Armstrong et al. \
                found no value; it does not enter the dynamics). Friction is measured at the motor and reflected \
                as G^2 B and |G| Tc. Gravity 9.81 m/s^2 along -z.",
        home: vec![0.0, FRAC_PI_4, PI, 0.0, FRAC_PI_4, 0.0],
        arm: ArmSpec::Serial(SerialArmSpec {
            convention: DhConvention::Standard,
            gravity: [0.0, 0.0, -9.81],
            links: rows.into_iter().zip(drives).map(|(r, d)| revolute(r, d)).collect(),
        }),
    }
}

fn stanford_arm() -> LibraryModel {
    let direct = |jm: f64| Drive { jm, gear: 1.0, b: 0.0, tc: [0.0; 2] };
    let row = |d: f64, alpha: f64, mass: f64, com: [f64; 3], inertia: [f64; 3]| Row {
        d,
        a: 0.0,
        alpha,
        mass,
        com,
        inertia,
    };
    let links = vec![
        revolute(row(0.412, -FRAC_PI_2, 9.29, [0.0, 0.0175, -0.1105], [0.276, 0.255, 0.071]), direct(0.953)),
        revolute(row(0.154, FRAC_PI_2, 5.01, [0.0, -1.054, 0.0], [0.108, 0.018, 0.100]), direct(2.193)),
        DhLink {
            joint: JointKind::Prismatic,
            a: 0.0203,
            theta: -FRAC_PI_2,
            mass: 4.25,
            com: [0.0, 0.0, -6.447],
            inertia: [2.51, 2.51, 0.006, 0.0, 0.0, 0.0],
            motor_inertia: 0.782,
            ..DhLink::default()
        },
        revolute(row(0.0, -FRAC_PI_2, 1.08, [0.0, 0.092, -0.054], [0.002, 0.001, 0.001]), direct(0.106)),
        revolute(row(0.0, FRAC_PI_2, 0.630, [0.0, 0.566, 0.003], [0.003, 0.0004, 0.0]), direct(0.097)),
        revolute(row(0.0, 0.0, 0.51, [0.0, 0.0, 1.554], [0.013, 0.013, 0.0003]), direct(0.020)),
    ];
    LibraryModel {
        name: "stanford-arm",
        title: "Stanford arm (Scheinman), standard DH, joint 3 prismatic",
        source: "Kinematics: Stanford AIM-177, Figure 2.3; dynamics: R. P. Paul, \"Robot Manipulators: \
                 Mathematics, Programming and Control\", MIT Press 1981, Tables 6.5 and 6.6; as tabulated in the \
                 Robotics Toolbox for Python, roboticstoolbox/models/DH/Stanford.py",
        notes: "Reproduced exactly as the toolbox publishes it, so results can be compared with it. Gear ratios \
                are unknown and set to 1; the motor inertias are the published reflected armature inertias. \
                Several centres of mass (links 2, 3, 5, 6: 1.054, 6.447, 0.566, 1.554 m) are large for an arm \
                of this size and look like a unit slip in the toolbox's transcription; check them against Paul's \
                tables before relying on absolute torques. Joint 3 travels 0.3048-1.27 m.",
        home: vec![0.0, FRAC_PI_4, 0.6, 0.0, FRAC_PI_4, 0.0],
        arm: ArmSpec::Serial(SerialArmSpec {
            convention: DhConvention::Standard,
            gravity: [0.0, 0.0, -9.81],
            links,
        }),
    }
}

fn panda() -> LibraryModel {
    // Modified DH rows (a_(i-1), d_i, alpha_(i-1)) from Franka's published kinematics.
    let kinematics = [
        (0.0, 0.333, 0.0),
        (0.0, 0.0, -FRAC_PI_2),
        (0.0, 0.316, FRAC_PI_2),
        (0.0825, 0.0, FRAC_PI_2),
        (-0.0825, 0.384, -FRAC_PI_2),
        (0.0, 0.0, FRAC_PI_2),
        (0.088, 0.0, FRAC_PI_2),
    ];
    // Gaz et al., supplementary Tables VIII and IX: mass, centre of mass, and the
    // barycentric inertia [Ixx, Ixy, Ixz, Iyy, Iyz, Izz], in the link frame.
    let inertials: [(f64, [f64; 3], [f64; 6]); 7] = [
        (
            4.970684,
            [3.875e-3, 2.081e-3, 0.0],
            [7.0337e-1, -1.39e-4, 6.772e-3, 7.0661e-1, 1.9169e-2, 9.117e-3],
        ),
        (
            0.646926,
            [-3.141e-3, -2.872e-2, 3.495e-3],
            [7.962e-3, -3.925e-3, 1.0254e-2, 2.811e-2, 7.04e-4, 2.5995e-2],
        ),
        (
            3.228604,
            [2.7518e-2, 3.9252e-2, -6.6502e-2],
            [3.7242e-2, -4.761e-3, -1.1396e-2, 3.6155e-2, -1.2805e-2, 1.083e-2],
        ),
        (
            3.587895,
            [-5.317e-2, 1.04419e-1, 2.7454e-2],
            [2.5853e-2, 7.796e-3, -1.332e-3, 1.9552e-2, 8.641e-3, 2.8323e-2],
        ),
        (
            1.225946,
            [-1.1953e-2, 4.1065e-2, -3.8437e-2],
            [3.5549e-2, -2.117e-3, -4.037e-3, 2.9474e-2, 2.29e-4, 8.627e-3],
        ),
        (
            1.666555,
            [6.0149e-2, -1.4117e-2, -1.0517e-2],
            [1.964e-3, 1.09e-4, -1.158e-3, 4.354e-3, 3.41e-4, 5.433e-3],
        ),
        (
            0.735522,
            [1.0517e-2, -4.252e-3, 6.1597e-2],
            [1.2516e-2, -4.28e-4, -1.196e-3, 1.0027e-2, -7.41e-4, 4.815e-3],
        ),
    ];
    let links = kinematics
        .into_iter()
        .zip(inertials)
        .map(|((a, d, alpha), (mass, com, [ixx, ixy, ixz, iyy, iyz, izz]))| DhLink {
            a,
            d,
            alpha,
            mass,
            com,
            inertia: [ixx, iyy, izz, ixy, ixz, iyz],
            ..DhLink::default()
        })
        .collect();
    LibraryModel {
        name: "panda",
        title: "Franka Emika Panda, 7 joints, modified DH, identified dynamic parameters (no hand)",
        source: "C. Gaz, M. Cognetti, A. Oliva, P. Robuffo Giordano, A. De Luca, \"Dynamic Identification of the \
                 Franka Emika Panda Robot With Retrieval of Feasible Parameters Using Penalty-Based \
                 Optimization\", IEEE Robotics and Automation Letters 4(4):4147-4154, 2019, supplementary \
                 material Tables VIII and IX; kinematics: Franka's published modified DH table",
        notes: "Arm only, up to the flange: add the hand or a tool as a payload. Link 1's centre of mass along its \
                axis is unidentifiable and published as 0. The paper's sigmoid friction model is not included \
                (add friction as a disturbance). Gravity 9.81 m/s^2 along -z.",
        home: vec![0.0, -0.3, 0.0, -2.2, 0.0, 2.0, FRAC_PI_4],
        arm: ArmSpec::Serial(SerialArmSpec {
            convention: DhConvention::Modified,
            gravity: [0.0, 0.0, -9.81],
            links,
        }),
    }
}

//! The parameters a log can be fitted to: per joint, the link's ten inertial parameters about
//! its frame's origin, the reflected rotor inertia where the arm's format carries one (DH), and
//! the joint's friction. The torque is linear in them: tau = Y(q, qdot, qddot) theta.

use nalgebra::{DMatrix, DVector};

use crate::model::{Friction, JointKind, ModelData, PARAMETERS_PER_LINK, SerialChain};
use crate::spec::ArmSpec;

/// How the friction of each joint is written: what the arm's format can carry back.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrictionForm {
    /// Viscous and Coulomb with a level for each direction (DH rows: `coulomb_friction [Tc+, Tc-]`).
    Asymmetric,
    /// Viscous and one Coulomb level (URDF's `<dynamics damping friction>`).
    Symmetric,
}

/// The fitted parameterisation of one arm: its chain (the prior, the arm as given) and
/// which parameters each joint contributes.
#[derive(Debug, Clone)]
pub struct Parameterisation {
    /// The arm as given: its kinematics, and the values the fit starts from.
    pub chain: SerialChain,
    /// Whether each joint carries a rotor inertia I_a (DH rows do, URDF has no field for it).
    pub rotor: bool,
    /// The friction's form.
    pub friction: FrictionForm,
    n: usize,
}

/// Inertial parameters' names in [`SerialChain::parameters`] order.
const INERTIAL: [&str; PARAMETERS_PER_LINK] =
    ["m", "mx", "my", "mz", "Ixx", "Ixy", "Iyy", "Ixz", "Iyz", "Izz", "Ia"];

/// A link's inertial parameters in the order they are preferred as leaders of base
/// parameters (an earlier one survives, a later one that depends on it is folded into it),
/// links base to tip. It follows the classic regrouping (Gautier and Khalil, 1990), written
/// for a joint axis along coordinate `k` of the link frame (z in modified DH and most URDF,
/// y or z in standard DH): a link's moment about the other perpendicular axis, its first
/// moment along the joint axis and its mass come last (they fold into the link's other
/// moments and into the link before it).
fn preference(k: usize) -> [usize; PARAMETERS_PER_LINK] {
    // Indices of [SerialChain::parameters]: m 0, m c 1..4, Ixx 4, Ixy 5, Iyy 6, Ixz 7, Iyz 8, Izz 9, Ia 10.
    let diagonal = [4, 6, 9];
    let first_moment = [1, 2, 3];
    let (a, b) = ((k + 1) % 3, (k + 2) % 3);
    [diagonal[a], 5, 7, 8, diagonal[k], first_moment[a], first_moment[b], 10, diagonal[b], first_moment[k], 0]
}

impl Parameterisation {
    /// The parameterisation of a serial arm (DH or URDF), or why there is none.
    pub fn of(arm: &ArmSpec) -> Result<Self, String> {
        let (rotor, friction) = match arm {
            ArmSpec::Serial(_) => (true, FrictionForm::Asymmetric),
            ArmSpec::Urdf(_) => (false, FrictionForm::Symmetric),
            ArmSpec::TwoLinkPlanar(_) => {
                return Err("the two-link elbow's closed form has no link parameters to identify; \
                            give the arm as a DH table or URDF"
                    .to_string());
            }
        };
        let chain = match crate::model::Arm::from_spec(arm) {
            crate::model::Arm::Serial(c) => *c,
            crate::model::Arm::TwoLink(_) => unreachable!("matched above"),
        };
        use crate::model::Dynamics;
        let n = chain.dof();
        Ok(Self { chain, rotor, friction, n })
    }

    /// Joints.
    pub fn joints(&self) -> usize {
        self.n
    }

    /// Whether joint `k` is prismatic.
    pub fn prismatic(&self, k: usize) -> bool {
        self.chain.joint_kind(k) == JointKind::Prismatic
    }

    /// Parameters per joint.
    pub fn per_joint(&self) -> usize {
        let inertial = if self.rotor { PARAMETERS_PER_LINK } else { PARAMETERS_PER_LINK - 1 };
        inertial + self.friction_count()
    }

    fn friction_count(&self) -> usize {
        match self.friction {
            FrictionForm::Asymmetric => 3,
            FrictionForm::Symmetric => 2,
        }
    }

    /// Parameters in all.
    pub fn count(&self) -> usize {
        self.per_joint() * self.n
    }

    /// Every parameter's name, e.g. `Izz_3` or `Fv_1` (joints from 1).
    pub fn names(&self) -> Vec<String> {
        let friction: &[&str] = match self.friction {
            FrictionForm::Asymmetric => &["Fv", "Fc+", "Fc-"],
            FrictionForm::Symmetric => &["Fv", "Fc"],
        };
        let inertial = &INERTIAL[..self.inertial_count()];
        (1..=self.n).flat_map(|j| inertial.iter().chain(friction).map(move |p| format!("{p}_{j}"))).collect()
    }

    /// The units of each parameter.
    pub fn units(&self) -> Vec<&'static str> {
        let inertial = [
            "kg", "kg m", "kg m", "kg m", "kg m^2", "kg m^2", "kg m^2", "kg m^2", "kg m^2", "kg m^2",
            "kg m^2",
        ];
        let friction: &[&str] = match self.friction {
            FrictionForm::Asymmetric => &["N m s/rad", "N m", "N m"],
            FrictionForm::Symmetric => &["N m s/rad", "N m"],
        };
        (0..self.n).flat_map(|_| inertial[..self.inertial_count()].iter().chain(friction).copied()).collect()
    }

    fn inertial_count(&self) -> usize {
        if self.rotor { PARAMETERS_PER_LINK } else { PARAMETERS_PER_LINK - 1 }
    }

    /// The parameters' indices in the order they are preferred as leaders of base parameters.
    pub fn preference(&self) -> Vec<usize> {
        let per = self.per_joint();
        let inertial = self.inertial_count();
        (0..self.n)
            .flat_map(|j| {
                let axis = self.chain.axis_in_link_frame(j);
                let k = (0..3).max_by(|&a, &b| axis[a].abs().total_cmp(&axis[b].abs())).expect("three");
                let order = preference(k).into_iter().filter(move |&p| p < inertial);
                order.chain(inertial..per).map(move |p| j * per + p)
            })
            .collect()
    }

    /// The arm's own parameter values (the prior).
    pub fn values(&self) -> Vec<f64> {
        let mut inertial = vec![0.0; PARAMETERS_PER_LINK * self.n];
        self.chain.parameters(&mut inertial);
        let (per, count) = (self.per_joint(), self.inertial_count());
        let mut out = vec![0.0; self.count()];
        for j in 0..self.n {
            let p = &mut out[j * per..(j + 1) * per];
            p[..count].copy_from_slice(&inertial[j * PARAMETERS_PER_LINK..j * PARAMETERS_PER_LINK + count]);
            let f = self.chain.joint_friction(j);
            match self.friction {
                FrictionForm::Asymmetric => {
                    p[count..].copy_from_slice(&[f.viscous, f.coulomb_positive, f.coulomb_negative])
                }
                FrictionForm::Symmetric => p[count..].copy_from_slice(&[f.viscous, f.coulomb_positive]),
            }
        }
        out
    }

    /// The chain with every parameter set from `theta` (laid out as [`Self::values`]).
    pub fn chain_with(&self, theta: &[f64]) -> SerialChain {
        let mut chain = self.chain.clone();
        let (per, count) = (self.per_joint(), self.inertial_count());
        let mut inertial = vec![0.0; PARAMETERS_PER_LINK * self.n];
        for j in 0..self.n {
            let p = &theta[j * per..(j + 1) * per];
            inertial[j * PARAMETERS_PER_LINK..j * PARAMETERS_PER_LINK + count].copy_from_slice(&p[..count]);
            let friction = match self.friction {
                FrictionForm::Asymmetric => Friction {
                    viscous: p[count],
                    coulomb_positive: p[count + 1],
                    coulomb_negative: p[count + 2],
                },
                FrictionForm::Symmetric => Friction {
                    viscous: p[count],
                    coulomb_positive: p[count + 1],
                    coulomb_negative: -p[count + 1],
                },
            };
            chain.set_joint_friction(j, friction);
        }
        chain.set_parameters(&inertial);
        chain
    }

    /// A workspace for [`Self::regressor`].
    pub fn workspace(&self) -> Workspace {
        use crate::model::Dynamics;
        Workspace {
            data: self.chain.data(),
            inertial: DMatrix::zeros(self.n, PARAMETERS_PER_LINK * self.n),
            q: DVector::zeros(self.n),
            qdot: DVector::zeros(self.n),
            qddot: DVector::zeros(self.n),
        }
    }

    /// Y(q, qdot, qddot) (n x [`Self::count`]) into `y`: Y theta = M(q) qddot + C(q, qdot) qdot
    /// + G(q) + F(qdot), friction included.
    pub fn regressor(
        &self,
        ws: &mut Workspace,
        q: &[f64],
        qdot: &[f64],
        qddot: &[f64],
        y: &mut DMatrix<f64>,
    ) {
        ws.q.copy_from_slice(q);
        ws.qdot.copy_from_slice(qdot);
        ws.qddot.copy_from_slice(qddot);
        self.chain.regressor(&mut ws.data.chain, &ws.q, &ws.qdot, &ws.qdot, &ws.qddot, &mut ws.inertial);
        let (per, count) = (self.per_joint(), self.inertial_count());
        y.fill(0.0);
        for row in 0..self.n {
            for j in 0..self.n {
                for p in 0..count {
                    y[(row, j * per + p)] = ws.inertial[(row, j * PARAMETERS_PER_LINK + p)];
                }
            }
            let v = qdot[row];
            let f = row * per + count;
            y[(row, f)] = v;
            match self.friction {
                FrictionForm::Asymmetric => {
                    y[(row, f + 1)] = if v > 0.0 { 1.0 } else { 0.0 };
                    y[(row, f + 2)] = if v < 0.0 { 1.0 } else { 0.0 };
                }
                FrictionForm::Symmetric => {
                    y[(row, f + 1)] = if v > 0.0 {
                        1.0
                    } else if v < 0.0 {
                        -1.0
                    } else {
                        0.0
                    }
                }
            }
        }
    }
}

/// Buffers for [`Parameterisation::regressor`] (allocated once per fit).
#[derive(Debug, Clone)]
pub struct Workspace {
    data: ModelData,
    inertial: DMatrix<f64>,
    q: DVector<f64>,
    qdot: DVector<f64>,
    qddot: DVector<f64>,
}

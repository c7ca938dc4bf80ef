//! The actual arm of a run: a base model plus a payload and parameter
//! variations in time.

use nalgebra::Vector3;

use crate::model::{Arm, SerialChain, TwoLinkPlanar};
use crate::spec::{ArmParameter, ArmSpec, ParameterVariation, PayloadSpec, RobotSpec, TwoLinkParams};

/// How the plant changes in time.
#[derive(Debug, Clone)]
enum Schedule {
    /// Nothing varies.
    Fixed,
    /// Two-link parameters rebuilt in place at each update (the model is small and `Copy`).
    TwoLink { base: TwoLinkParams, payload: Option<PayloadSpec>, variations: Vec<ParameterVariation> },
    /// A serial chain whose link masses vary and that may carry a payload: the
    /// current chain's inertials are reset from `base` and changed in place.
    Serial { base: Box<SerialChain>, payload: Option<PayloadSpec>, variations: Vec<ParameterVariation> },
}

/// The plant's model at the current time. When nothing varies, [`Plant::update`]
/// is a no-op; updates never allocate.
#[derive(Debug, Clone)]
pub struct Plant {
    schedule: Schedule,
    current: Arm,
}

fn attached(load: &PayloadSpec, t: f64) -> bool {
    t >= load.attach_at && load.detach_at.is_none_or(|d| t < d)
}

/// A parameter's value at `t` under one variation, from its value `p0` before it.
fn varied(v: &ParameterVariation, p0: f64, t: f64) -> f64 {
    match *v {
        ParameterVariation::Step { at, value, .. } if t >= at => value,
        ParameterVariation::Step { .. } => p0,
        ParameterVariation::Sinusoid { amplitude, frequency, phase, .. } => {
            p0 + amplitude * (2.0 * std::f64::consts::PI * frequency * t + phase).sin()
        }
    }
}

impl Plant {
    /// The actual arm of a validated robot spec.
    pub fn new(spec: &RobotSpec) -> Self {
        let current = Arm::from_spec(&spec.actual);
        let varies = spec.payload.is_some() || !spec.variations.is_empty();
        let schedule = match (&spec.actual, &current) {
            (ArmSpec::TwoLinkPlanar(base), _) if varies => Schedule::TwoLink {
                base: *base,
                payload: spec.payload.clone(),
                variations: spec.variations.clone(),
            },
            (ArmSpec::Serial(_) | ArmSpec::Urdf(_), Arm::Serial(chain)) if varies => Schedule::Serial {
                base: chain.clone(),
                payload: spec.payload.clone(),
                variations: spec.variations.clone(),
            },
            _ => Schedule::Fixed,
        };
        let mut plant = Self { schedule, current };
        plant.update(0.0);
        plant
    }

    /// True when the model changes in time.
    pub fn is_time_varying(&self) -> bool {
        !matches!(self.schedule, Schedule::Fixed)
    }

    /// Brings the model to time `t`.
    pub fn update(&mut self, t: f64) {
        match &self.schedule {
            Schedule::Fixed => {}
            Schedule::TwoLink { .. } => {
                let p = self.params_at(t).expect("two-link schedule");
                self.current = Arm::TwoLink(TwoLinkPlanar::new(&p));
            }
            Schedule::Serial { base, payload, variations } => {
                let Arm::Serial(chain) = &mut self.current else {
                    unreachable!("serial schedules hold serial arms")
                };
                chain.copy_inertials_from(base);
                for v in variations {
                    if let ArmParameter::LinkMass(k) = v.parameter() {
                        let m0 = chain.link_mass(k);
                        chain.scale_link(k, varied(v, m0, t) / m0);
                    }
                }
                if let Some(load) = payload.as_ref().filter(|l| attached(l, t)) {
                    // At the origin of the last body's frame (DH: the tip; URDF: the last joint).
                    chain.add_tip_mass(load.mass, load.inertia, Vector3::zeros());
                }
            }
        }
    }

    /// The model at the last updated time.
    pub fn arm(&self) -> &Arm {
        &self.current
    }

    /// For a two-link plant, the physical parameters at time `t` (payload folded into link 2).
    pub fn params_at(&self, t: f64) -> Option<TwoLinkParams> {
        let Schedule::TwoLink { base, payload, variations } = &self.schedule else {
            return None;
        };
        let mut p = *base;
        for v in variations {
            let parameter = v.parameter();
            p.set_parameter(parameter, varied(v, p.parameter(parameter), t));
        }
        Some(match payload {
            Some(load) if attached(load, t) => with_tip_mass(p, load),
            _ => p,
        })
    }
}

/// Folds a point mass at the tip of link 2 into link 2's mass, centre of mass and inertia.
fn with_tip_mass(mut p: TwoLinkParams, load: &PayloadSpec) -> TwoLinkParams {
    let lc2 = p.lc2.unwrap_or(p.l2 / 2.0);
    let mass = p.m2 + load.mass;
    let com = (p.m2 * lc2 + load.mass * p.l2) / mass;
    p.i2 += p.m2 * (lc2 - com).powi(2) + load.mass * (p.l2 - com).powi(2) + load.inertia;
    p.m2 = mass;
    p.lc2 = Some(com);
    p
}

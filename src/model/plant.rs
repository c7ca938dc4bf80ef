//! The actual arm of a run: a base model plus a payload and parameter
//! variations in time.

use nalgebra::Vector3;

use super::{Arm, SerialChain, TwoLinkPlanar};
use crate::spec::{ArmSpec, ParameterVariation, PayloadSpec, RobotSpec, TwoLinkParams};

/// How the plant changes in time.
#[derive(Debug, Clone)]
enum Schedule {
    /// Nothing varies.
    Fixed,
    /// Two-link parameters rebuilt in place at each update (the model is small and `Copy`).
    TwoLink { base: TwoLinkParams, payload: Option<PayloadSpec>, variations: Vec<ParameterVariation> },
    /// A serial chain with a payload: both arms are built up front and switched.
    SerialPayload { unloaded: Arm, loaded: Arm, payload: PayloadSpec },
}

/// The plant's model at the current time. When nothing varies, [`Plant::update`]
/// is a no-op; updates never allocate.
#[derive(Debug, Clone)]
pub struct Plant {
    schedule: Schedule,
    current: Arm,
    /// For a serial chain with a payload: whether the loaded arm is the current one.
    loaded_now: bool,
}

fn attached(load: &PayloadSpec, t: f64) -> bool {
    t >= load.attach_at && load.detach_at.is_none_or(|d| t < d)
}

impl Plant {
    /// The actual arm of a validated robot spec.
    pub fn new(spec: &RobotSpec) -> Self {
        let current = Arm::from_spec(&spec.actual);
        let schedule = match (&spec.actual, &spec.payload) {
            (ArmSpec::TwoLinkPlanar(base), payload) if payload.is_some() || !spec.variations.is_empty() => {
                Schedule::TwoLink {
                    base: *base,
                    payload: payload.clone(),
                    variations: spec.variations.clone(),
                }
            }
            (ArmSpec::Serial(_) | ArmSpec::Urdf(_), Some(load)) => {
                let Arm::Serial(chain) = &current else { unreachable!("serial specs build serial arms") };
                let mut chain: SerialChain = (**chain).clone();
                // At the origin of the last body's frame (DH: the tip; URDF: the last joint).
                chain.add_tip_mass(load.mass, load.inertia, Vector3::zeros());
                Schedule::SerialPayload {
                    unloaded: current.clone(),
                    loaded: Arm::Serial(Box::new(chain)),
                    payload: load.clone(),
                }
            }
            _ => Schedule::Fixed,
        };
        let mut plant = Self { schedule, current, loaded_now: false };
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
            Schedule::SerialPayload { payload, .. } => self.loaded_now = attached(payload, t),
        }
    }

    /// The model at the last updated time.
    pub fn arm(&self) -> &Arm {
        match &self.schedule {
            Schedule::SerialPayload { loaded, unloaded, .. } => {
                if self.loaded_now {
                    loaded
                } else {
                    unloaded
                }
            }
            _ => &self.current,
        }
    }

    /// For a two-link plant, the physical parameters at time `t` (payload folded into link 2).
    pub fn params_at(&self, t: f64) -> Option<TwoLinkParams> {
        let Schedule::TwoLink { base, payload, variations } = &self.schedule else {
            return None;
        };
        let mut p = *base;
        for v in variations {
            match *v {
                ParameterVariation::Step { parameter, at, value } if t >= at => {
                    p.set_parameter(parameter, value)
                }
                ParameterVariation::Step { .. } => {}
                ParameterVariation::Sinusoid { parameter, amplitude, frequency, phase } => {
                    let p0 = p.parameter(parameter);
                    let w = 2.0 * std::f64::consts::PI * frequency;
                    p.set_parameter(parameter, p0 + amplitude * (w * t + phase).sin());
                }
            }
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

//! The actual arm of a run: a base model plus a payload and parameter
//! variations in time.

use super::{Arm, TwoLinkPlanar};
use crate::spec::{ArmSpec, ParameterVariation, PayloadSpec, RobotSpec, TwoLinkParams};

/// The plant's model at the current time. When nothing varies, [`Plant::update`]
/// is a no-op; otherwise it rebuilds the (small, `Copy`) model constants in place.
#[derive(Debug, Clone)]
pub struct Plant {
    base: TwoLinkParams,
    payload: Option<PayloadSpec>,
    variations: Vec<ParameterVariation>,
    current: Arm,
}

impl Plant {
    /// The actual arm of a validated robot spec.
    pub fn new(spec: &RobotSpec) -> Self {
        let ArmSpec::TwoLinkPlanar(base) = spec.actual;
        let mut plant = Self {
            base,
            payload: spec.payload.clone(),
            variations: spec.variations.clone(),
            current: Arm::from_spec(&spec.actual),
        };
        plant.rebuild(0.0);
        plant
    }

    /// True when the model changes in time.
    pub fn is_time_varying(&self) -> bool {
        self.payload.is_some() || !self.variations.is_empty()
    }

    /// Brings the model to time `t`.
    pub fn update(&mut self, t: f64) {
        if self.is_time_varying() {
            self.rebuild(t);
        }
    }

    /// The model at the last updated time.
    pub fn arm(&self) -> &Arm {
        &self.current
    }

    /// The physical parameters at time `t` (payload folded into link 2).
    pub fn params_at(&self, t: f64) -> TwoLinkParams {
        let mut p = self.base;
        for v in &self.variations {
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
        match &self.payload {
            Some(load) if t >= load.attach_at && load.detach_at.is_none_or(|d| t < d) => {
                with_tip_mass(p, load)
            }
            _ => p,
        }
    }

    fn rebuild(&mut self, t: f64) {
        self.current = Arm::TwoLink(TwoLinkPlanar::new(&self.params_at(t)));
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

//! Excitation design: a finite Fourier series per joint (Swevers et al., 1997) whose stacked
//! base regressor over one period is as well conditioned as CMA-ES finds it, within joint
//! position, velocity and acceleration limits. Each candidate's series are scaled, joint by
//! joint, until the tightest of its limits is met exactly (the series have zero mean, so q
//! about its centre, qdot and qddot scale with the coefficients): every candidate is feasible
//! and uses its limits, and the search needs no penalty. The objective is log cond(W D), the
//! condition number identification reports ([`super::estimate::unit_column_condition`]).

use serde::{Deserialize, Serialize};

use super::base::BaseParameters;
use super::estimate::{stacked, unit_column_condition};
use super::filter::Prepared;
use super::parameters::Parameterisation;
use crate::spec::{ArmSpec, FourierSeries, TrajectorySpec};
use crate::tune::cmaes::{CmaEs, default_population};

/// What to design.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields, default)]
pub struct ExciteSettings {
    /// The period, s. Default 10.
    pub period: f64,
    /// Harmonics per joint. Default 5.
    pub harmonics: usize,
    /// Samples of the period the condition number is computed on. Default 200.
    pub samples: usize,
    /// Each joint's centre, rad (or m). Default: the library model's home pose, else zeros.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub centre: Option<Vec<f64>>,
    /// Largest excursion from the centre, rad (or m), every joint. Default 1.
    pub range: f64,
    /// Largest |qdot|, rad/s, every joint. Default 1.5.
    pub velocity_limit: f64,
    /// Largest |qddot|, rad/s^2, every joint. Default 4.
    pub acceleration_limit: f64,
    /// CMA-ES generations. Default 150.
    pub generations: usize,
    /// Seed of the search.
    pub seed: u64,
}

impl Default for ExciteSettings {
    fn default() -> Self {
        Self {
            period: 10.0,
            harmonics: 5,
            samples: 200,
            centre: None,
            range: 1.0,
            velocity_limit: 1.5,
            acceleration_limit: 4.0,
            generations: 150,
            seed: 0,
        }
    }
}

/// A designed excitation.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Excitation {
    /// The trajectory (type `fourier`): put it in a spec's `trajectory`, or play it on the robot.
    #[cfg_attr(feature = "openapi", schema(value_type = Object))]
    pub trajectory: TrajectorySpec,
    /// cond(W D) of the design over one period.
    pub condition_number: f64,
    /// cond(W D) of a plain sinusoid under the same limits: every joint one sine (joint j at
    /// harmonic j mod `harmonics` + 1), phases spread over the joints, as large as the limits allow.
    pub sinusoid_condition_number: f64,
    /// Per joint, the largest |q - centre|, |qdot| and |qddot| of the design.
    pub peaks: Vec<[f64; 3]>,
    /// The settings used (defaults filled in).
    pub settings: ExciteSettings,
}

/// Designs an excitation for `arm`, or says what is wrong with the settings.
pub fn excite(arm: &ArmSpec, settings: &ExciteSettings) -> Result<Excitation, Vec<crate::spec::Problem>> {
    let model = Parameterisation::of(arm).map_err(|e| vec![crate::spec::Problem::new("/arm", e)])?;
    let n = model.joints();
    let mut s = settings.clone();
    let centre = s.centre.clone().unwrap_or_else(|| vec![0.0; n]);
    let mut problems = Vec::new();
    let mut positive = |name: &str, v: f64| {
        if !(v.is_finite() && v > 0.0) {
            problems.push(crate::spec::Problem::new(
                format!("/settings/{name}"),
                format!("must be a positive number, got {v}"),
            ));
        }
    };
    positive("period", s.period);
    positive("range", s.range);
    positive("velocity_limit", s.velocity_limit);
    positive("acceleration_limit", s.acceleration_limit);
    if centre.len() != n || centre.iter().any(|c| !c.is_finite()) {
        problems.push(crate::spec::Problem::new(
            "/settings/centre",
            format!("needs {n} finite values (one per joint)"),
        ));
    }
    if !(1..=20).contains(&s.harmonics) {
        problems.push(crate::spec::Problem::new(
            "/settings/harmonics",
            format!("must lie in [1, 20], got {}", s.harmonics),
        ));
    }
    if !(20..=5000).contains(&s.samples) {
        problems.push(crate::spec::Problem::new(
            "/settings/samples",
            format!("must lie in [20, 5000], got {}", s.samples),
        ));
    }
    if s.generations > 10_000 {
        problems.push(crate::spec::Problem::new(
            "/settings/generations",
            format!("must be at most 10000, got {}", s.generations),
        ));
    }
    if !problems.is_empty() {
        return Err(problems);
    }
    s.centre = Some(centre.clone());
    let base = BaseParameters::of(&model).map_err(|e| vec![crate::spec::Problem::new("/arm", e)])?;
    let design = Design { model: &model, base: &base, settings: &s, centre: &centre };
    let h = s.harmonics;
    let dim = 2 * n * h;
    // The plain sinusoid: one harmonic per joint, joint j's the (j mod h + 1)-th (the same one
    // for every joint would leave the regressor rank deficient), phases spread.
    let mut plain = vec![0.0; dim];
    for j in 0..n {
        let phase = 2.0 * std::f64::consts::PI * j as f64 / n as f64;
        let l = j % h;
        (plain[j * 2 * h + l], plain[j * 2 * h + h + l]) = (phase.cos(), phase.sin());
    }
    let sinusoid_condition_number = design.condition(&design.fitted(&plain));
    let start: Vec<f64> = (0..dim).map(|k| if k % h == 0 { 1.0 } else { 0.3 }).collect();
    let mut es = CmaEs::new(start, 0.5, default_population(dim), s.seed);
    let (mut best, mut best_x) = (f64::INFINITY, design.fitted(&plain));
    for _ in 0..s.generations {
        let mut scored: Vec<(f64, Vec<f64>)> = es
            .ask()
            .into_iter()
            .map(|x| {
                let fitted = design.fitted(&x);
                (design.condition(&fitted).ln(), fitted)
            })
            .collect();
        scored.sort_by(|a, b| a.0.total_cmp(&b.0));
        if scored[0].0 < best {
            (best, best_x) = (scored[0].0, scored[0].1.clone());
        }
        es.tell(&scored.into_iter().map(|(_, x)| x).collect::<Vec<_>>());
    }
    let data = design.motion(&best_x);
    let peaks = (0..n)
        .map(|j| {
            let peak = |v: &[f64], c: f64| v.iter().fold(0.0_f64, |m, x| m.max((x - c).abs()));
            [peak(&data.q[j], centre[j]), peak(&data.qdot[j], 0.0), peak(&data.qddot[j], 0.0)]
        })
        .collect();
    Ok(Excitation {
        trajectory: design.trajectory(&best_x),
        condition_number: best.exp(),
        sinusoid_condition_number,
        peaks,
        settings: s,
    })
}

/// One design problem: the arm, its base parameters, the limits.
struct Design<'a> {
    model: &'a Parameterisation,
    base: &'a BaseParameters,
    settings: &'a ExciteSettings,
    centre: &'a [f64],
}

impl Design<'_> {
    /// The coefficients x (per joint: a_1..a_h then b_1..b_h) scaled joint by joint so that the
    /// tightest limit is met exactly.
    fn fitted(&self, x: &[f64]) -> Vec<f64> {
        let (n, h) = (self.model.joints(), self.settings.harmonics);
        let data = self.motion(x);
        let mut out = x.to_vec();
        for j in 0..n {
            let peak = |v: &[f64], c: f64| v.iter().fold(0.0_f64, |m, x| m.max((x - c).abs()));
            let ratio = (peak(&data.q[j], self.centre[j]) / self.settings.range)
                .max(peak(&data.qdot[j], 0.0) / self.settings.velocity_limit)
                .max(peak(&data.qddot[j], 0.0) / self.settings.acceleration_limit);
            if ratio > 0.0 {
                out[j * 2 * h..(j + 1) * 2 * h].iter_mut().for_each(|v| *v /= ratio);
            }
        }
        out
    }

    fn trajectory(&self, x: &[f64]) -> TrajectorySpec {
        let h = self.settings.harmonics;
        let joints = (0..self.model.joints())
            .map(|j| FourierSeries {
                offset: self.centre[j],
                a: x[j * 2 * h..j * 2 * h + h].to_vec(),
                b: x[j * 2 * h + h..(j + 1) * 2 * h].to_vec(),
            })
            .collect();
        TrajectorySpec::Fourier { period: self.settings.period, joints }
    }

    /// The motion of x over one period, sampled, through the trajectory's own evaluator.
    fn motion(&self, x: &[f64]) -> Prepared {
        let n = self.model.joints();
        let trajectory = crate::trajectory::Trajectory::from_spec(&self.trajectory(x));
        let samples = self.settings.samples;
        let mut data = Prepared {
            t: Vec::with_capacity(samples),
            q: vec![Vec::with_capacity(samples); n],
            qdot: vec![Vec::with_capacity(samples); n],
            qddot: vec![Vec::with_capacity(samples); n],
            tau: vec![vec![0.0; samples]; n],
            cutoff_hz: None,
            trimmed: 0,
            dead_band: 0.0,
        };
        let mut reference = crate::trajectory::Reference::zeros(n);
        for k in 0..samples {
            let t = self.settings.period * k as f64 / samples as f64;
            trajectory.eval(&mut crate::trajectory::TimeTrig::at(t), &mut reference);
            data.t.push(t);
            for j in 0..n {
                data.q[j].push(reference.q[j]);
                data.qdot[j].push(reference.qdot[j]);
                data.qddot[j].push(reference.qddot[j]);
            }
        }
        data
    }

    fn condition(&self, x: &[f64]) -> f64 {
        unit_column_condition(&stacked(self.model, self.base, &self.motion(x)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_design_is_at_least_twice_as_well_conditioned_as_a_plain_sinusoid_within_the_limits() {
        let arm = crate::library::find("puma560").unwrap().arm;
        let home = crate::library::find("puma560").unwrap().home;
        let settings = ExciteSettings {
            harmonics: 3,
            samples: 60,
            generations: 40,
            centre: Some(home.clone()),
            ..ExciteSettings::default()
        };
        let e = excite(&arm, &settings).unwrap();
        assert!(
            e.condition_number <= 0.5 * e.sinusoid_condition_number,
            "{} against {}",
            e.condition_number,
            e.sinusoid_condition_number
        );
        for p in &e.peaks {
            assert!(p[0] <= 1.0 + 1e-9 && p[1] <= 1.5 + 1e-9 && p[2] <= 4.0 + 1e-9, "{p:?}");
            // The tightest limit is met.
            assert!(((p[0] / 1.0).max(p[1] / 1.5).max(p[2] / 4.0) - 1.0).abs() < 1e-9, "{p:?}");
        }
        // The design is a trajectory a spec runs: a valid spec with it.
        let mut spec = crate::spec::SimulationSpec::default();
        spec.robot.nominal = arm.clone();
        spec.robot.actual = arm;
        spec.trajectory = e.trajectory.clone();
        spec.initial_state.q = home;
        spec.initial_state.qdot = vec![0.0; 6];
        spec.controller = crate::spec::ControllerSpec::Ctc(crate::spec::CtcGains {
            kp: vec![25.0; 6].into(),
            kv: vec![10.0; 6].into(),
        });
        spec.validate(&crate::spec::Limits::default()).unwrap();
    }

    #[test]
    fn a_fourier_series_is_the_series_swevers_writes() {
        let series = FourierSeries { offset: 0.3, a: vec![0.4, -0.2], b: vec![0.1, 0.5] };
        let trajectory = crate::trajectory::Trajectory::from_spec(&TrajectorySpec::Fourier {
            period: 4.0,
            joints: vec![series.clone()],
        });
        let w = 2.0 * std::f64::consts::PI / 4.0;
        let mut r = crate::trajectory::Reference::zeros(1);
        for t in [0.0, 0.7, 3.1, 9.0] {
            trajectory.eval(&mut crate::trajectory::TimeTrig::at(t), &mut r);
            let (mut q, mut qd, mut qdd) = (series.offset, 0.0, 0.0);
            for l in 0..2 {
                let wl = w * (l + 1) as f64;
                let (a, b) = (series.a[l], series.b[l]);
                q += a / wl * (wl * t).sin() - b / wl * (wl * t).cos();
                qd += a * (wl * t).cos() + b * (wl * t).sin();
                qdd += -a * wl * (wl * t).sin() + b * wl * (wl * t).cos();
            }
            assert!(
                (r.q[0] - q).abs() < 1e-14
                    && (r.qdot[0] - qd).abs() < 1e-14
                    && (r.qddot[0] - qdd).abs() < 1e-13,
                "t = {t}"
            );
        }
    }
}

//! Named, ready-to-run specs: the paper's three cases as Section 4 reads
//! literally, the reading that reproduces it, and the library's arms under the
//! same controller with a payload the nominal model does not know about.

use crate::spec::*;

/// A named spec with a sentence about what it is.
#[derive(Debug, Clone)]
pub struct Preset {
    /// Identifier, e.g. `paper-case-3`.
    pub name: &'static str,
    /// What it shows.
    pub description: &'static str,
    /// The spec.
    pub spec: SimulationSpec,
}

fn paper_base(actual: TwoLinkParams, disturbed: bool, controller: ControllerSpec) -> SimulationSpec {
    SimulationSpec {
        robot: RobotSpec {
            nominal: ArmSpec::TwoLinkPlanar(TwoLinkParams::paper_nominal()),
            actual: ArmSpec::TwoLinkPlanar(actual),
            payload: None,
            variations: Vec::new(),
        },
        disturbances: if disturbed { vec![DisturbanceSpec::Paper {}] } else { Vec::new() },
        controller,
        ..SimulationSpec::default()
    }
}

/// Every preset.
pub fn all() -> Vec<Preset> {
    let ctc = ControllerSpec::Ctc(CtcGains::default());
    vec![
        Preset {
            name: "paper-case-1",
            description: "Section 4, case 1: CTC (Kp = 8, Kv = 5.5) on the exact model, no disturbance",
            spec: paper_base(TwoLinkParams::paper_nominal(), false, ctc.clone()),
        },
        Preset {
            name: "paper-case-2",
            description: "Section 4, case 2: the same CTC on the Table 1 actual arm (2 x nominal) with f = [sin t, cos t]",
            spec: paper_base(TwoLinkParams::paper_actual(), true, ctc),
        },
        Preset {
            name: "paper-case-3",
            description: "Section 4, case 3, read literally: case 2 plus the fuzzy compensator, 30 single-antecedent rules, \
                          global normalisation (eq. 4), Gamma = 9 as the inverse gain of eq. (21), Q = 15 I, \
                          previous-sample acceleration",
            spec: paper_base(
                TwoLinkParams::paper_actual(),
                true,
                ControllerSpec::CtcFuzzy(CtcFuzzySpec::default()),
            ),
        },
        Preset {
            name: "paper-case-3-reproduced",
            description: "Case 3 under the reading that shows the published behaviour (docs/reproduction.md): \
                          per-input normalisation, Gamma = 9 as the adaptation rate, desired acceleration as the \
                          fuzzy input; everything else as paper-case-3",
            spec: paper_base(
                TwoLinkParams::paper_actual(),
                true,
                ControllerSpec::CtcFuzzy(CtcFuzzySpec {
                    normalisation: Normalisation::PerInput,
                    gamma_convention: GammaConvention::Rate,
                    acceleration_source: AccelerationSource::Desired,
                    ..CtcFuzzySpec::default()
                }),
            ),
        },
    ]
    .into_iter()
    .chain(library_presets())
    .collect()
}

/// A library arm tracking sinusoids about its home configuration while it
/// carries a payload its nominal model does not include, against viscous
/// friction it does not model either.
fn library_run(model: &str, payload: f64, controller: ControllerSpec) -> SimulationSpec {
    let m = crate::library::find(model).expect("library model");
    let n = m.home.len();
    let joints = m
        .home
        .iter()
        .enumerate()
        .map(|(i, &offset)| SinusoidSum {
            offset,
            components: vec![SinusoidComponent { amplitude: 0.3, omega: 1.0 + 0.25 * i as f64, phase: 0.0 }],
        })
        .collect();
    SimulationSpec {
        robot: RobotSpec {
            nominal: m.arm.clone(),
            actual: m.arm,
            payload: Some(PayloadSpec { mass: payload, inertia: 0.0, attach_at: 0.0, detach_at: None }),
            variations: Vec::new(),
        },
        initial_state: InitialState { q: m.home, qdot: vec![0.0; n] },
        trajectory: TrajectorySpec::Sinusoids { joints },
        disturbances: vec![DisturbanceSpec::Viscous { coefficient: vec![0.5; n] }],
        controller,
        simulation: SimulationSettings { t_end: 10.0, ..SimulationSettings::default() },
        ..SimulationSpec::default()
    }
}

/// CTC with Kp = 25, Kv = 10 on every joint.
fn library_ctc(n: usize) -> ControllerSpec {
    ControllerSpec::Ctc(CtcGains { kp: vec![25.0; n].into(), kv: vec![10.0; n].into() })
}

/// The same CTC plus the fuzzy compensator under the reproducing reading, with
/// the tracking error and its rate as inputs (the library arms' joint angles sit
/// far from the paper's membership centres): the n-joint default controller.
fn library_fuzzy(n: usize) -> ControllerSpec {
    ControllerSpec::default_for(n)
}

/// The presets on library arms.
fn library_presets() -> Vec<Preset> {
    vec![
        Preset {
            name: "puma560-ctc",
            description: "PUMA 560 (library) tracking 0.3 rad sinusoids about its nominal pose with an unmodelled \
                          2 kg payload and viscous friction: CTC alone (Kp = 25, Kv = 10)",
            spec: library_run("puma560", 2.0, library_ctc(6)),
        },
        Preset {
            name: "puma560-ctc-fuzzy",
            description: "As puma560-ctc, with the fuzzy compensator added (reproducing reading; inputs qddot, \
                          qdot, e)",
            spec: library_run("puma560", 2.0, library_fuzzy(6)),
        },
        Preset {
            name: "stanford-arm-ctc-fuzzy",
            description: "Stanford arm (library, joint 3 prismatic) with an unmodelled 1 kg payload: CTC + fuzzy",
            spec: library_run("stanford-arm", 1.0, library_fuzzy(6)),
        },
        Preset {
            name: "panda-ctc-fuzzy",
            description: "Franka Panda (library, 7 joints) carrying an unmodelled 1 kg payload at the flange: \
                          CTC + fuzzy",
            spec: library_run("panda", 1.0, library_fuzzy(7)),
        },
    ]
}

/// The preset called `name`.
pub fn find(name: &str) -> Option<Preset> {
    all().into_iter().find(|p| p.name == name)
}

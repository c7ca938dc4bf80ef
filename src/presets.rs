//! Named, ready-to-run specs: the paper's three cases as Section 4 reads literally.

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
        disturbances: if disturbed { vec![DisturbanceSpec::Paper] } else { Vec::new() },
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
}

/// The preset called `name`.
pub fn find(name: &str) -> Option<Preset> {
    all().into_iter().find(|p| p.name == name)
}

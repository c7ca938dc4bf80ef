//! Bad input is refused before anything runs, each problem named by a JSON Pointer.

use torquelab::document::parse_spec;
use torquelab::sim;
use torquelab::spec::*;

use crate::common::*;

fn problems(spec: &SimulationSpec) -> Vec<Problem> {
    sim::prepare(spec, &Limits::default()).err().unwrap_or_default()
}

fn has(problems: &[Problem], pointer: &str, text: &str) -> bool {
    problems.iter().any(|p| p.pointer == pointer && p.message.contains(text))
}

fn actual(spec: &mut SimulationSpec) -> &mut TwoLinkParams {
    let ArmSpec::TwoLinkPlanar(p) = &mut spec.robot.actual else { unreachable!() };
    p
}

#[test]
fn every_problem_is_reported_at_once() {
    let mut spec = preset("paper-case-3");
    actual(&mut spec).m2 = -1.0;
    actual(&mut spec).l1 = 0.0;
    actual(&mut spec).i1 = 0.0;
    spec.simulation.dt = 0.0;
    spec.initial_state.q = vec![1.0];
    let p = problems(&spec);
    assert!(has(&p, "/robot/actual/m2", "mass must be positive, got -1"), "{p:?}");
    assert!(has(&p, "/robot/actual/l1", "length must be positive, got 0"));
    assert!(has(&p, "/robot/actual/i1", "positive definite"));
    assert!(has(&p, "/simulation/dt", "time step must be positive"));
    assert!(has(&p, "/initial_state/q", "one value per joint (2), got 1"));
    assert_eq!(p.len(), 5, "{p:?}");
    let shown = p[0].to_string();
    assert_eq!(shown, "/robot/actual/m2: mass must be positive, got -1");
}

#[test]
fn non_finite_numbers_are_refused() {
    let mut spec = preset("paper-case-2");
    actual(&mut spec).m1 = f64::NAN;
    spec.simulation.t_end = f64::INFINITY;
    spec.initial_state.qdot = vec![0.0, f64::NEG_INFINITY];
    let p = problems(&spec);
    assert!(has(&p, "/robot/actual/m1", "finite"));
    assert!(has(&p, "/simulation/t_end", "finite"));
    assert!(has(&p, "/initial_state/qdot/1", "finite"));
}

#[test]
fn too_many_steps_are_refused_with_the_limit_named() {
    let mut spec = preset("paper-case-1");
    spec.simulation.dt = 1e-7;
    let p = problems(&spec);
    assert!(has(&p, "/simulation/dt", "exceeds the limit of 5000000 steps"), "{p:?}");
    let tight = Limits { max_steps: 1000, ..Limits::default() };
    let p = sim::prepare(&preset("paper-case-1"), &tight).err().unwrap();
    assert!(has(&p, "/simulation/dt", "20000 steps exceeds the limit of 1000"), "{p:?}");
}

#[test]
fn wrong_vector_lengths_are_refused_everywhere() {
    let mut spec = preset("paper-case-3");
    spec.controller = ControllerSpec::CtcFuzzy(CtcFuzzySpec {
        gamma: vec![9.0; 4].into(),
        riccati_q: RiccatiQ::Diagonal(vec![15.0; 2]),
        ..CtcFuzzySpec::default()
    });
    spec.disturbances.push(DisturbanceSpec::Viscous { coefficient: vec![1.0, 2.0, 3.0] });
    spec.simulation.torque_limit = Some(vec![1.0]);
    let p = problems(&spec);
    assert!(has(&p, "/controller/gamma", "one value per joint (2), got 4"), "{p:?}");
    assert!(has(&p, "/controller/riccati_q/diagonal", "got 2"));
    assert!(has(&p, "/disturbances/1/coefficient", "got 3"));
    assert!(has(&p, "/simulation/torque_limit", "got 1"));
}

#[test]
fn q_without_a_riccati_solution_is_refused_before_running() {
    let mut spec = preset("paper-case-3");
    if let ControllerSpec::CtcFuzzy(f) = &mut spec.controller {
        f.riccati_q = RiccatiQ::Diagonal(vec![30.0; 4]);
    }
    let p = problems(&spec);
    assert_eq!(p.len(), 1);
    assert_eq!(p[0].pointer, "/controller/riccati_q");
    assert!(
        p[0].message.contains("Q = diag(30, 30, 30, 30)") && p[0].message.contains("imaginary axis"),
        "{}",
        p[0].message
    );
}

#[test]
fn fuzzy_settings_are_checked() {
    let mut spec = preset("paper-case-3");
    spec.controller = ControllerSpec::CtcFuzzy(CtcFuzzySpec {
        sets: vec![
            MembershipSpec::Gaussian { centre: 0.0, width: 0.0 },
            MembershipSpec::Triangular { left: 1.0, peak: 0.0, right: 2.0 },
        ],
        rules: RuleStructure::ProductGrid,
        inputs: vec![
            FuzzySignal::Qddot,
            FuzzySignal::Qdot,
            FuzzySignal::Q,
            FuzzySignal::E,
            FuzzySignal::Edot,
            FuzzySignal::Q,
            FuzzySignal::Q,
            FuzzySignal::Q,
        ],
        initial_weights: Some(vec![vec![0.0; 3]]),
        riccati_q: RiccatiQ::Full(vec![
            vec![1.0, 2.0, 0.0, 0.0],
            vec![0.0, 1.0, 0.0, 0.0],
            vec![0.0; 4],
            vec![0.0; 4],
        ]),
        ..CtcFuzzySpec::default()
    });
    let p = problems(&spec);
    assert!(has(&p, "/controller/sets/0/width", "must be positive"), "{p:?}");
    assert!(has(&p, "/controller/sets/1", "left < peak < right"));
    assert!(has(&p, "/controller/rules", "65536 rules exceed the limit of 20000"));
    assert!(has(&p, "/controller/initial_weights", "needs 2 rows"));
    assert!(has(&p, "/controller/riccati_q/full", "symmetric"));
}

#[test]
fn json_errors_name_the_field() {
    let cases = [
        (
            r#"{"robot": {"actual": {"model": "two_link_planar", "m1": 1, "m2": 1, "l1": 1, "l2": 1, "i1": 1, "i2": 1, "mass3": 2}}}"#,
            "/robot/actual/mass3",
            "unknown field",
        ),
        (r#"{"simulation": {"dt": "fast"}}"#, "/simulation/dt", "invalid type"),
        (r#"{"controller": {"type": "lqr"}}"#, "/controller/type", "unknown variant `lqr`"),
        (
            r#"{"disturbances": [{"type": "viscous", "coefficient": [1, 2], "extra": 1}]}"#,
            "/disturbances/0/extra",
            "unknown field",
        ),
        (r#"{"record": {"series": ["q", "torque"]}}"#, "/record/series/1", "unknown variant"),
        (r#"{"simulatoin": {}}"#, "/simulatoin", "unknown field"),
        (r#"{"simulation": {"dt": 1e999}}"#, "/simulation/dt", "out of range"),
    ];
    for (json, pointer, text) in cases {
        let p = parse_spec(json).expect_err(json);
        assert_eq!(p.pointer, pointer, "{json}: {p:?}");
        assert!(p.message.contains(text), "{json}: {p:?}");
    }
    let p = parse_spec(r#"{"simulation": {"dt": 0.1"#).unwrap_err();
    assert!(p.message.contains("EOF"), "{p:?}");
}

#[test]
fn a_valid_spec_round_trips_through_json() {
    for preset in torquelab::presets::all() {
        let text = serde_json::to_string(&preset.spec).unwrap();
        assert_eq!(parse_spec(&text).unwrap(), preset.spec, "{}", preset.name);
    }
}

#[test]
fn sampling_periods_must_align_with_dt() {
    let mut spec = preset("paper-case-1");
    spec.simulation.control_period = Some(0.0025);
    spec.record.period = Some(0.0015);
    let p = problems(&spec);
    assert!(has(&p, "/simulation/control_period", "whole multiple"), "{p:?}");
    assert!(has(&p, "/record/period", "whole multiple"));
    spec.simulation.control_period = Some(0.003);
    spec.record.period = Some(0.005);
    assert!(problems(&spec).is_empty());
}

#[test]
fn every_unknown_field_is_named_at_once_with_the_nearest_valid_name() {
    let text = r#"{"simulaton": {"t_end": 1}, "controller": {"type": "ctc_fuzzy", "gama": [1, 1]},
                   "record": {"evry": 10}}"#;
    let errors = torquelab::document::parse_json_all::<SimulationSpec>(text.as_bytes()).unwrap_err();
    let problems: Vec<String> = errors.iter().map(|e| e.problem.to_string()).collect();
    assert_eq!(problems.len(), 3, "{problems:?}");
    assert!(
        problems.iter().any(|p| p.starts_with("/simulaton: unknown field `simulaton`")
            && p.contains("did you mean `simulation`?")),
        "{problems:?}"
    );
    assert!(
        problems.iter().any(|p| p.starts_with("/controller/gama:") && p.contains("did you mean `gamma`?")),
        "{problems:?}"
    );
    assert!(
        problems.iter().any(|p| p.starts_with("/record/evry:") && p.contains("did you mean `every`?")),
        "{problems:?}"
    );
    let e = torquelab::document::parse_json_all::<SimulationSpec>(br#"{"controller": {"type": "ctc_fuzy"}}"#)
        .unwrap_err();
    assert!(e[0].problem.message.contains("did you mean `ctc_fuzzy`?"), "{:?}", e[0].problem);
    // A syntax error is reported alone.
    let e = torquelab::document::parse_json_all::<SimulationSpec>(b"{\"simulation\": ").unwrap_err();
    assert!(e.len() == 1 && e[0].syntax);
}

#[test]
fn a_refused_urdf_is_reported_once_without_per_joint_cascades() {
    // The Panda's two fingers branch its tree: refused unless they are locked.
    let urdf = crate::serial::shared_model("panda.urdf");
    let mut spec = preset("paper-case-1");
    let arm =
        ArmSpec::Urdf(UrdfArmSpec { urdf, locked_joints: Default::default(), gravity: [0.0, 0.0, -9.81] });
    spec.robot.nominal = arm.clone();
    spec.robot.actual = arm;
    let problems = spec.validate(&Limits::default()).unwrap_err();
    assert!(problems.iter().any(|p| p.pointer == "/robot/nominal/urdf"), "{problems:?}");
    assert!(!problems.iter().any(|p| p.message.contains("one value per joint")), "cascade: {problems:?}");
    assert!(!problems.iter().any(|p| p.message.contains("actual arm has")), "cascade: {problems:?}");
}

#[test]
fn a_sweep_pointer_typo_gets_the_nearest_pointer_to_a_number() {
    let request: torquelab::job::JobRequest = serde_json::from_value(serde_json::json!({
        "kind": "sweep",
        "base": {},
        "parameters": [
            {"pointer": "/robot/actual/mm2", "values": {"type": "list", "values": [1, 2]}},
            {"pointer": "/controller/gama/1", "values": {"type": "list", "values": [1, 2]}}
        ]
    }))
    .unwrap();
    let problems = torquelab::job::expand(&request, &Limits::default(), 100).unwrap_err();
    assert_eq!(problems[0].pointer, "/parameters/0/pointer");
    assert!(problems[0].message.contains("did you mean \"/robot/actual/m2\"?"), "{problems:?}");
    assert!(problems[1].message.contains("did you mean \"/controller/gamma/1\"?"), "{problems:?}");
}

#[test]
fn an_unknown_field_before_broken_json_is_reported_as_the_syntax_error_it_is() {
    let e =
        torquelab::document::parse_json_all::<SimulationSpec>(br#"{"simulaton": {}, "record" {"every": 1}}"#)
            .unwrap_err();
    assert_eq!(e.len(), 1);
    assert!(e[0].syntax, "{:?}", e[0]);
}

#[test]
fn legal_but_suspect_settings_come_back_as_warnings_at_their_field() {
    let run = |spec: &SimulationSpec| sim::simulate(spec, &Limits::default()).unwrap();
    let mut quiet = preset("paper-case-1");
    quiet.simulation.t_end = 2.0;
    assert_eq!(run(&quiet).warnings, vec![], "the paper's set-up is not suspect");
    // A coarse step for RK4 on the elbow.
    let mut coarse = quiet.clone();
    coarse.simulation.dt = 0.5;
    let w = run(&coarse).warnings;
    assert_eq!(w.len(), 1, "{w:?}");
    assert_eq!(w[0].pointer, "/simulation/dt");
    assert!(w[0].message.contains("fastest time constant") && w[0].message.contains("use dt <="), "{w:?}");
    // A control period too coarse for the paper's sin 3t.
    let mut slow = quiet.clone();
    slow.simulation.control_period = Some(0.25);
    let w = run(&slow).warnings;
    assert!(
        w.iter().any(|w| w.pointer == "/simulation/control_period" && w.message.contains("omega = 3 rad/s")),
        "{w:?}"
    );
    // A torque limit the controller keeps hitting; a generous one is not.
    let mut limited = quiet.clone();
    limited.simulation.torque_limit = Some(vec![1.0, 1.0]);
    let w = run(&limited).warnings;
    let saturated = w.iter().find(|w| w.pointer == "/simulation/torque_limit").expect("a saturation warning");
    assert!(saturated.message.contains("% of the control evaluations"), "{saturated:?}");
    limited.simulation.torque_limit = Some(vec![1e6, 1e6]);
    assert!(run(&limited).warnings.iter().all(|w| w.pointer != "/simulation/torque_limit"));
}

#[test]
fn implausible_gains_and_unmeetable_tolerances_are_refused_with_their_range() {
    let mut huge = preset("paper-case-1");
    if let ControllerSpec::CtcFuzzy(f) = &mut huge.controller {
        f.kp = vec![1e300, 1e300].into();
    } else {
        huge.controller =
            ControllerSpec::Ctc(CtcGains { kp: vec![1e300, 1e300].into(), kv: vec![1.0, 1.0].into() });
    }
    let p = huge.validate(&Limits::default()).unwrap_err();
    assert!(
        p.iter().any(|p| p.pointer == "/controller/kp/0" && p.message.contains("plausible range [0, 1e9]")),
        "{p:?}"
    );
    let mut loud = preset("paper-case-2");
    loud.disturbances = vec![
        DisturbanceSpec::Step { magnitude: vec![1.7e308, 1.0], at: 0.5 },
        DisturbanceSpec::Viscous { coefficient: vec![0.0, 1e12] },
    ];
    loud.simulation.torque_limit = Some(vec![1e10, 5.0]);
    let p = loud.validate(&Limits::default()).unwrap_err();
    for (pointer, what) in [
        ("/disturbances/0/magnitude/0", "step magnitude 1.7e308"),
        ("/disturbances/1/coefficient/1", "viscous coefficient 1e12"),
        ("/simulation/torque_limit/0", "torque limit 1e10"),
    ] {
        assert!(
            p.iter().any(|p| p.pointer == pointer
                && p.message.contains(what)
                && p.message.contains("[-1e9, 1e9]")),
            "{pointer}: {p:?}"
        );
    }
    assert_eq!(p.len(), 3, "{p:?}");
    let mut tight = preset("paper-case-1");
    tight.simulation.integrator = IntegratorKind::DormandPrince45;
    tight.simulation.rtol = 1e-300;
    tight.simulation.atol = 1e-300;
    let p = tight.validate(&Limits::default()).unwrap_err();
    assert!(p.iter().any(|p| p.pointer == "/simulation/rtol" && p.message.contains("[1e-13, 1e0]")), "{p:?}");
    assert!(
        p.iter().any(|p| p.pointer == "/simulation/atol" && p.message.contains("step size collapses")),
        "{p:?}"
    );
}

#[test]
fn a_run_that_blows_up_names_the_quantity_that_failed_not_the_inertia_matrix() {
    // The largest accepted gains with a step far too large for them: the error
    // dynamics are unstable under RK4 and the state leaves its bounds.
    let mut spec = preset("paper-case-1");
    spec.controller = ControllerSpec::Ctc(CtcGains { kp: vec![1e9, 1e9].into(), kv: vec![1e5, 1e5].into() });
    spec.simulation.t_end = 1.0;
    let result = sim::simulate(&spec, &Limits::default()).unwrap();
    assert_eq!(result.status, sim::RunStatus::Diverged);
    assert!(!result.message.contains("positive definite"), "{}", result.message);
    assert!(
        ["divergence limit", "stopped being finite", "torque on joint", "not finite"]
            .iter()
            .any(|w| result.message.contains(w)),
        "{}",
        result.message
    );
    assert!(
        result.warnings.iter().any(|w| w.pointer == "/simulation/dt"),
        "the step was flagged too: {:?}",
        result.warnings
    );
}

/// Found by schemathesis once the document stated its bounds: a nominal inertia
/// of 5e-324 (positive, so valid) about a centre of mass on the joint makes M0 nearly singular, and the recorded
/// lumped uncertainty rho = M0^-1 [...] overflowed while the run "completed",
/// with nulls (NaN) in its series. A recorded value that is not finite now ends
/// the run as diverged, naming it, and the series keep only finite samples.
#[test]
fn a_recorded_value_that_overflows_ends_the_run_naming_it_and_no_nan_is_kept() {
    let mut spec = preset("paper-case-3");
    let ArmSpec::TwoLinkPlanar(nominal) = &mut spec.robot.nominal else { panic!("the elbow") };
    // With its centre of mass on the joint, link 2's inertia about it is i2 alone.
    (nominal.i2, nominal.lc2) = (5e-324, Some(0.0));
    spec.simulation.t_end = 0.5;
    spec.record.series = vec![SeriesName::E, SeriesName::Rho];
    let result = sim::simulate(&spec, &Limits::default()).unwrap();
    assert_eq!(result.status, sim::RunStatus::Diverged, "{}", result.message);
    assert!(
        result.message.contains("the recorded rho [") && result.message.contains("M0"),
        "{}",
        result.message
    );
    let series = &result.series;
    let columns = series.e.iter().flatten().chain(series.rho.iter().flatten());
    assert!(columns.clone().all(|c| c.len() == series.t.len()), "every column as long as t");
    assert!(columns.flatten().all(|v| v.is_finite()), "no value that is not finite is kept");
}

#[test]
fn implausible_masses_lengths_and_inertias_are_refused_with_their_range_on_every_arm_model() {
    let mut elbow = preset("paper-case-2");
    let torquelab::spec::ArmSpec::TwoLinkPlanar(actual) = &mut elbow.robot.actual else { panic!() };
    actual.m2 = 1e7;
    actual.l1 = 5e3;
    actual.i1 = 1e9;
    let p = elbow.validate(&Limits::default()).unwrap_err();
    for (pointer, range) in [
        ("/robot/actual/m2", "[-1e5, 1e5]"),
        ("/robot/actual/l1", "[-1e3, 1e3]"),
        ("/robot/actual/i1", "[-1e6, 1e6]"),
    ] {
        assert!(p.iter().any(|p| p.pointer == pointer && p.message.contains(range)), "{pointer}: {p:?}");
    }
    let mut puma = preset("puma560-ctc");
    let torquelab::spec::ArmSpec::Serial(chain) = &mut puma.robot.nominal else { panic!() };
    chain.links[1].mass = 2e5;
    chain.links[2].a = -4e3;
    chain.links[3].inertia[0] = 5e6;
    puma.robot.payload.as_mut().unwrap().mass = 1e6;
    let p = puma.validate(&Limits::default()).unwrap_err();
    for pointer in [
        "/robot/nominal/links/1/mass",
        "/robot/nominal/links/2/a",
        "/robot/nominal/links/3/inertia/0",
        "/robot/payload/mass",
    ] {
        assert!(
            p.iter().any(|p| p.pointer == pointer && p.message.contains("plausible range")),
            "{pointer}: {p:?}"
        );
    }
    // Every preset and library arm is within the ranges.
    for preset in torquelab::presets::all() {
        assert!(preset.spec.validate(&Limits::default()).is_ok(), "{}", preset.name);
    }
}

/// A step longer than the run is refused: its record period (`record.every` steps) overflowed to
/// infinity and was answered as null where the document promises a number (schemathesis found it).
#[test]
fn a_step_longer_than_the_run_is_refused() {
    let mut spec = preset("paper-case-1");
    spec.simulation.t_end = 4e16;
    spec.simulation.dt = 6.8e307;
    let p = problems(&spec);
    assert!(has(&p, "/simulation/dt", "longer than the run (t_end = 40000000000000000 s)"), "{p:?}");
    spec.simulation.dt = spec.simulation.t_end;
    assert!(!problems(&spec).iter().any(|p| p.message.contains("longer than the run")));
}

/// A URDF that does not read (a branched tree) is its own problem, and no cascade: the paper's
/// trajectory is not refused for "0 joints" beside it (issue 40, item 4).
#[test]
fn a_branched_urdf_is_one_problem_per_arm_and_no_cascade() {
    let link = |name: &str| {
        format!(
            r#"<link name="{name}"><inertial><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial></link>"#
        )
    };
    let joint = |name: &str, child: &str| {
        format!(
            r#"<joint name="{name}" type="revolute"><parent link="base"/><child link="{child}"/><axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="10" velocity="1"/></joint>"#
        )
    };
    let urdf = format!(
        r#"<robot name="branched"><link name="base"/>{}{}{}{}</robot>"#,
        link("a"),
        link("b"),
        joint("j1", "a"),
        joint("j2", "b")
    );
    let arm = serde_json::json!({"model": "urdf", "urdf": urdf});
    let spec = serde_json::json!({"robot": {"nominal": arm, "actual": arm}, "controller": {"type": "ctc"}});
    let spec = parse_spec(&spec.to_string()).unwrap();
    let p = problems(&spec);
    assert_eq!(p.len(), 2, "{p:?}");
    assert!(
        has(&p, "/robot/nominal/urdf", "branched tree") && has(&p, "/robot/actual/urdf", "branched tree")
    );
}

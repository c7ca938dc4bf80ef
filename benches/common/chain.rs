//! A test arm shared by the benchmarks: a DH chain of any number of joints.

use torquelab::spec::*;

/// A DH chain of `n` revolute joints alternating twist, with CTC gains.
pub fn chain(n: usize) -> SimulationSpec {
    let link = |k: usize| DhLink {
        a: 0.1,
        alpha: if k.is_multiple_of(2) { 1.2 } else { -0.7 },
        d: 0.05,
        mass: 1.0,
        com: [-0.05, 0.0, 0.01],
        inertia: [0.01, 0.012, 0.008, 0.0, 0.0, 0.0],
        ..DhLink::default()
    };
    let arm = ArmSpec::Serial(SerialArmSpec {
        convention: DhConvention::Standard,
        gravity: [0.0, 0.0, -9.81],
        links: (0..n).map(link).collect(),
    });
    let mut spec = SimulationSpec {
        robot: RobotSpec { nominal: arm.clone(), actual: arm, payload: None, variations: Vec::new() },
        controller: ControllerSpec::Ctc(CtcGains { kp: vec![25.0; n].into(), kv: vec![10.0; n].into() }),
        ..SimulationSpec::default()
    };
    spec.fit_defaults_to_arm();
    spec
}

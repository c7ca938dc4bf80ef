//! The UR5 run of `ctc_fuzzy_run_5s/6_joint_ur5` (`benches/simulate.rs`), shared with the core's
//! example `preset_run` so that both time the same spec.

use torquelab_core::presets;
use torquelab_core::spec::{
    ArmSpec, ControllerSpec, DisturbanceSpec, InitialState, RiccatiQ, RobotSpec, SimulationSpec,
    TrajectorySpec, UrdfArmSpec,
};

/// The shared UR5 URDF (`urdf`, its text) as both the nominal model and the plant, the paper's
/// fuzzy controller for six joints, a constant set point, viscous friction, 5 s.
pub fn ur5_ctc_fuzzy(urdf: String) -> SimulationSpec {
    let arm =
        ArmSpec::Urdf(UrdfArmSpec { urdf, locked_joints: Default::default(), gravity: [0.0, 0.0, -9.81] });
    let mut s = presets::find("paper-case-3-reproduced").expect("the preset").spec;
    s.robot = RobotSpec { nominal: arm.clone(), actual: arm, payload: None, variations: Vec::new() };
    s.initial_state = InitialState { q: vec![0.2; 6], qdot: vec![0.0; 6] };
    s.trajectory = TrajectorySpec::Constant { position: vec![0.5; 6] };
    s.disturbances = vec![DisturbanceSpec::Viscous { coefficient: vec![0.5; 6] }];
    if let ControllerSpec::CtcFuzzy(f) = &mut s.controller {
        f.kp = vec![8.0; 6].into();
        f.kv = vec![5.5; 6].into();
        f.gamma = vec![9.0; 6].into();
        f.riccati_q = RiccatiQ::Diagonal(vec![15.0; 12]);
    }
    s.simulation.t_end = 5.0;
    s
}

//! Nothing allocates inside the integration loop: the number of heap
//! allocations of a run does not depend on how many steps it takes.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use torquelab::sim::{self, NoObserver};
use torquelab::spec::*;

use crate::common::*;

struct Counting;

thread_local! {
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

// SAFETY: defers to the system allocator; only counts calls on this thread.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations_of_run(spec: &SimulationSpec) -> u64 {
    let prepared = sim::prepare(spec, &Limits::default()).unwrap();
    let before = ALLOCATIONS.with(Cell::get);
    let result = sim::run(prepared, &mut NoObserver);
    let after = ALLOCATIONS.with(Cell::get);
    assert_eq!(result.status, sim::RunStatus::Completed, "{}", result.message);
    after - before
}

fn specs() -> Vec<(&'static str, SimulationSpec)> {
    let mut out = vec![
        ("case 3", preset("paper-case-3")),
        ("case 3 reproduced", preset("paper-case-3-reproduced")),
        ("case 2", preset("paper-case-2")),
    ];
    let mut busy = preset("paper-case-3-reproduced");
    busy.disturbances.push(DisturbanceSpec::TorqueNoise {
        std: vec![0.1, 0.1],
        sample_period: 0.01,
        seed: 3,
    });
    busy.disturbances.push(DisturbanceSpec::MeasurementNoise {
        q_std: vec![1e-4; 2],
        qdot_std: vec![1e-3; 2],
        sample_period: 0.01,
        seed: 4,
    });
    busy.disturbances.push(DisturbanceSpec::Stribeck {
        coulomb: vec![1.0; 2],
        stiction: vec![1.5; 2],
        stribeck_velocity: vec![0.1; 2],
        viscous: None,
        sharpness: 50.0,
    });
    busy.robot.payload = Some(PayloadSpec { mass: 1.0, inertia: 0.0, attach_at: 0.5, detach_at: Some(1.5) });
    busy.simulation.control_period = Some(0.005);
    out.push(("noise, friction, payload, zero-order hold", busy));
    let mut kinematic = preset("paper-case-3");
    kinematic.record.series.extend([SeriesName::Frames, SeriesName::FramesDesired, SeriesName::EeError]);
    out.push(("case 3 with the arm's points", kinematic));
    let mut puma = preset("puma560-ctc");
    puma.record.series = vec![SeriesName::Frames, SeriesName::FramesDesired, SeriesName::EeError];
    out.push(("PUMA 560 with the arm's points", puma));
    let mut spectrum = preset("paper-case-3");
    spectrum.record.spectrum_segment = Some(256);
    out.push(("case 3 with the torque spectrum", spectrum));
    let mut adaptive = preset("paper-case-2");
    adaptive.simulation.integrator = IntegratorKind::DormandPrince45;
    out.push(("Dormand-Prince", adaptive));
    let mut pid = preset("paper-case-2");
    pid.controller = ControllerSpec::Pid(PidSpec {
        kp: vec![100.0; 2].into(),
        ki: vec![10.0; 2].into(),
        kv: vec![20.0; 2].into(),
        integral_limit: 1.0,
        gravity_compensation: true,
    });
    out.push(("PID", pid));
    let link = |a: f64, joint| DhLink {
        joint,
        a,
        alpha: 0.5,
        d: 0.1,
        theta: 0.0,
        mass: 2.0,
        com: [-0.1, 0.0, 0.02],
        inertia: [0.02, 0.03, 0.04, 0.0, 0.0, 0.0],
        motor_inertia: 1e-4,
        gear_ratio: 20.0,
        ..DhLink::default()
    };
    let arm = ArmSpec::Serial(SerialArmSpec {
        convention: DhConvention::Standard,
        gravity: [0.0, 0.0, -9.81],
        links: vec![
            link(0.3, JointKind::Revolute),
            link(0.2, JointKind::Prismatic),
            link(0.1, JointKind::Revolute),
        ],
    });
    let mut serial = preset("paper-case-1");
    serial.robot = RobotSpec {
        nominal: arm.clone(),
        actual: arm,
        payload: Some(PayloadSpec { mass: 0.5, inertia: 0.0, attach_at: 0.5, detach_at: Some(2.0) }),
        variations: vec![ParameterVariation::Sinusoid {
            parameter: ArmParameter::LinkMass(1),
            amplitude: 0.5,
            frequency: 1.0,
            phase: 0.0,
        }],
    };
    serial.initial_state = InitialState { q: vec![0.1; 3], qdot: vec![0.0; 3] };
    serial.trajectory = TrajectorySpec::Constant { position: vec![0.2; 3] };
    serial.controller = ControllerSpec::Ctc(CtcGains { kp: vec![25.0; 3].into(), kv: vec![10.0; 3].into() });
    out.push(("serial chain with payload and a varying link mass", serial.clone()));
    // The comparison controllers, on the elbow and (those with a model regressor) the chain.
    let v = |x: f64, n: usize| vec![x; n];
    let comparators = |n: usize| {
        vec![
            ControllerSpec::CtcNdob(CtcNdobSpec {
                kp: v(8.0, n).into(),
                kv: v(5.5, n).into(),
                observer_gain: v(10.0, n).into(),
            }),
            ControllerSpec::Adrc(AdrcSpec {
                observer_bandwidth: v(40.0, n).into(),
                controller_bandwidth: v(8.0, n).into(),
            }),
            ControllerSpec::Tde(TdeSpec {
                kp: v(25.0, n).into(),
                kv: v(10.0, n).into(),
                m_bar: v(0.1, n).into(),
            }),
            ControllerSpec::SlotineLi(SlotineLiSpec {
                lambda: v(5.0, n).into(),
                kd: v(30.0, n).into(),
                gamma: vec![0.05].into(),
                initial_parameters: None,
            }),
            ControllerSpec::RbfNn(
                serde_json::from_value(serde_json::json!({"lambda": v(5.0, n), "kv": v(20.0, n)})).unwrap(),
            ),
        ]
    };
    for (arm, base) in [("elbow", preset("paper-case-3")), ("serial chain", serial)] {
        for controller in comparators(base.dof()) {
            let mut spec = base.clone();
            spec.simulation.control_period = Some(2.0 * spec.simulation.dt);
            let kind = serde_json::to_value(&controller).unwrap()["type"].as_str().unwrap().to_string();
            spec.controller = controller;
            out.push((Box::leak(format!("{kind} on the {arm}").into_boxed_str()), spec));
        }
    }
    out
}

#[test]
fn allocation_count_does_not_grow_with_the_number_of_steps() {
    for (name, spec) in specs() {
        let counts: Vec<u64> = [1.0, 4.0]
            .iter()
            .map(|&t_end| {
                let mut s = spec.clone();
                s.simulation.t_end = t_end;
                allocations_of_run(&s)
            })
            .collect();
        assert_eq!(counts[0], counts[1], "{name}: allocations {counts:?} grew with the run length");
    }
}

#[test]
fn a_serial_chain_evaluated_with_its_data_allocates_nothing_per_call() {
    use nalgebra::{DMatrix, DVector};
    use torquelab::model::{Arm, Dynamics, JointTrig};
    let arm = Arm::from_spec(&torquelab::library::find("puma560").unwrap().arm);
    let n = arm.dof();
    let mut data = arm.data();
    let (q, v) = (DVector::from_element(n, 0.3), DVector::from_element(n, -0.2));
    let mut trig = JointTrig::zeros(n);
    trig.set::<0>(&q);
    let (mut m, mut h, mut g) = (DMatrix::zeros(n, n), DVector::zeros(n), DVector::zeros(n));
    let before = ALLOCATIONS.with(Cell::get);
    for _ in 0..10 {
        arm.mass_matrix(&mut data, &q, &mut m);
        arm.bias(&mut data, &q, &v, &mut h);
        arm.gravity(&mut data, &q, &mut g);
        arm.mass_and_bias(&mut data, &trig, &v, &mut m, &mut h);
        std::hint::black_box(arm.energy(&mut data, &q, &v));
    }
    assert_eq!(ALLOCATIONS.with(Cell::get) - before, 0);
}

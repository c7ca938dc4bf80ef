use torquelab::{presets, sim, spec::*};
fn main() {
    for p in presets::all() {
        let r = sim::simulate(&p.spec, &Limits::default()).unwrap();
        println!(
            "{} {:?} rms {:?} tail {:?} maxtau {:?} wall {:.3}",
            p.name,
            r.status,
            r.metrics.rms_error,
            r.metrics.rms_error_tail,
            r.metrics.max_abs_torque,
            r.wall_time_s
        );
    }
    for (norm, conv, acc) in [
        (
            Normalisation::Global,
            GammaConvention::Rate,
            AccelerationSource::PreviousSample,
        ),
        (
            Normalisation::PerInput,
            GammaConvention::InverseGain,
            AccelerationSource::PreviousSample,
        ),
        (
            Normalisation::PerInput,
            GammaConvention::Rate,
            AccelerationSource::PreviousSample,
        ),
        (
            Normalisation::None,
            GammaConvention::InverseGain,
            AccelerationSource::PreviousSample,
        ),
        (
            Normalisation::None,
            GammaConvention::Rate,
            AccelerationSource::PreviousSample,
        ),
        (
            Normalisation::Global,
            GammaConvention::Rate,
            AccelerationSource::Desired,
        ),
        (
            Normalisation::PerInput,
            GammaConvention::Rate,
            AccelerationSource::Desired,
        ),
    ] {
        let mut s = presets::find("paper-case-3").unwrap().spec;
        if let ControllerSpec::CtcFuzzy(f) = &mut s.controller {
            f.normalisation = norm;
            f.gamma_convention = conv;
            f.acceleration_source = acc;
        }
        let r = sim::simulate(&s, &Limits::default()).unwrap();
        println!(
            "{norm:?} {conv:?} {acc:?}: {:?} rms {:?} tail {:?} maxtau {:?} tv {:?}",
            r.status,
            r.metrics.rms_error,
            r.metrics.rms_error_tail,
            r.metrics.max_abs_torque,
            r.metrics.torque_variation
        );
    }
}

//! The sharing network through the instance, as an importer drives it: `layers.secondary`'s
//! start value, the `comm.*` variables and their refusals, a lost link, and FMU states
//! (get/set and serialized) taken mid-period with samples in flight, and `fmi2Reset`.

use super::*;
use crate::model::tests::{design, grid};
use crate::model::tests_exchange::secondary_design;

fn instance_of(d: &Design) -> Instance {
    let text = d.to_json_pretty();
    let guid = Instance::guid_of(&text, "d.json").unwrap();
    Instance::new("test", &text, "d.json", &guid).unwrap()
}

fn vr(i: &Instance, name: &str) -> u32 {
    i.table()
        .by_name(name)
        .unwrap_or_else(|| panic!("{name}"))
        .value_reference
}

fn boolean(i: &mut Instance, name: &str) -> bool {
    let mut v = [0];
    let r = vr(i, name);
    i.get::<Boolean>(&[r], &mut v).unwrap();
    v[0] != 0
}

fn reals(i: &mut Instance, names: &[String]) -> Vec<f64> {
    let vrs: Vec<u32> = names.iter().map(|n| vr(i, n)).collect();
    let mut v = vec![0.0; vrs.len()];
    i.get::<Real>(&vrs, &mut v).unwrap();
    v
}

/// Every Real output and local, by name.
fn observed(i: &Instance) -> Vec<String> {
    i.table()
        .variables()
        .iter()
        .filter(|v| {
            v.var_type == crate::variables::VarType::Real
                && matches!(
                    v.causality,
                    crate::variables::Causality::Output | crate::variables::Causality::Local
                )
        })
        .map(|v| v.name.clone())
        .collect()
}

/// A started instance with `comm.period`, `comm.delay` and ideal converters, after a
/// +1 A load step per DG.
fn started(d: &Design, period: f64, delay: f64, off: &[&str]) -> Instance {
    let mut i = instance_of(d);
    start(&mut i, period, delay, off);
    i
}

/// Start `i` (instantiated) as [`started`] does.
fn start(i: &mut Instance, period: f64, delay: f64, off: &[&str]) {
    i.setup_experiment(None, 0.0, None).unwrap();
    i.enter_initialization_mode().unwrap();
    let (p, q, lim) = (
        vr(i, "comm.period"),
        vr(i, "comm.delay"),
        vr(i, "limits.enabled"),
    );
    i.set::<Real>(&[p, q], &[period, delay]).unwrap();
    i.set::<Boolean>(&[lim], &[0]).unwrap();
    for name in off {
        let r = vr(i, name);
        i.set::<Boolean>(&[r], &[0]).unwrap();
    }
    i.exit_initialization_mode().unwrap();
    let loads: Vec<u32> = ["DG1", "DG2", "DG3", "DG4"]
        .iter()
        .map(|g| vr(i, &format!("{g}.load.I")))
        .collect();
    let mut now = vec![0.0; 4];
    i.get::<Real>(&loads, &mut now).unwrap();
    let next: Vec<f64> = now.iter().map(|x| x + 1.0).collect();
    i.set::<Real>(&loads, &next).unwrap();
}

fn run(i: &mut Instance, h: f64, steps: usize) {
    for _ in 0..steps {
        let t = i.time();
        i.do_step(t, h).unwrap();
    }
}

#[test]
fn layers_secondary_starts_on_exactly_when_the_secondary_certificate_holds() {
    for (d, on) in [
        (secondary_design(true), true),
        (secondary_design(false), false),
        (design(&grid("paper-4dg.json"), 40.0), false),
    ] {
        let mut i = instance_of(&d);
        let start = i.table().by_name("layers.secondary").unwrap().start;
        assert_eq!(start, Some(crate::variables::Start::Boolean(on)));
        i.enter_initialization_mode().unwrap();
        assert_eq!(boolean(&mut i, "layers.secondary"), on);
        i.exit_initialization_mode().unwrap();
        assert_eq!(boolean(&mut i, "layers.secondary"), on);
    }
}

#[test]
fn the_comm_variables_follow_the_design_and_refuse_bad_values_by_name() {
    let d = secondary_design(true);
    let mut i = instance_of(&d);
    // one switch per link, a and b in the file's order
    let names: Vec<String> = i
        .table()
        .variables()
        .iter()
        .filter(|v| matches!(v.slot, crate::variables::Slot::LinkUp(_)))
        .map(|v| v.name.clone())
        .collect();
    let want: Vec<String> = d
        .secondary
        .as_ref()
        .unwrap()
        .links
        .iter()
        .map(|l| format!("comm.{}.{}.up", l.a, l.b))
        .collect();
    assert_eq!(names, want);
    assert_eq!(names[1], "comm.DG3.DG2.up");
    i.enter_initialization_mode().unwrap();
    assert!(names.iter().all(|n| boolean(&mut i, n)));
    // no secondary block: no switches, but the timing parameters
    let plain = instance_of(&design(&grid("paper-4dg.json"), 40.0));
    assert!(plain
        .table()
        .variables()
        .iter()
        .all(|v| !v.name.starts_with("comm.D")));
    assert!(plain.table().by_name("comm.period").is_some());
    // the timing: fixed, finite and >= 0
    let (p, q) = (vr(&i, "comm.period"), vr(&i, "comm.delay"));
    for bad in [-0.01, f64::NAN, f64::INFINITY] {
        let e = i
            .set::<Real>(&[p, q], &[0.01, bad])
            .unwrap_err()
            .to_string();
        assert!(e.contains("comm.delay"), "{e}");
    }
    let mut v = [1.0, 1.0];
    i.get::<Real>(&[p, q], &mut v).unwrap();
    assert_eq!(v, [0.0, 0.0], "a refused set stores nothing");
    i.exit_initialization_mode().unwrap();
    let e = i.set::<Real>(&[p], &[0.01]).unwrap_err();
    assert!(matches!(e, FmiError::NotSettable { .. }), "{e}");
    // the link switches are inputs: settable after initialization
    let up = vr(&i, "comm.DG3.DG2.up");
    i.set::<Boolean>(&[up], &[0]).unwrap();
    assert!(!boolean(&mut i, "comm.DG3.DG2.up"));
}

/// Losing a link through its input is the same FMU as a design without that link.
#[test]
fn a_link_switched_off_is_the_design_without_it() {
    let d = secondary_design(true);
    let mut lost = started(&d, 0.0, 0.0, &["comm.DG3.DG2.up"]);
    let mut without = d.clone();
    without.secondary.as_mut().unwrap().links.remove(1);
    let mut other = started(&without, 0.0, 0.0, &[]);
    run(&mut lost, 1e-3, 200);
    run(&mut other, 1e-3, 200);
    let names: Vec<String> = observed(&other);
    assert_eq!(reals(&mut lost, &names), reals(&mut other, &names));
    // and the link mattered
    let mut kept = started(&d, 0.0, 0.0, &[]);
    run(&mut kept, 1e-3, 200);
    assert_ne!(reals(&mut kept, &names), reals(&mut other, &names));
}

#[test]
fn fmu_states_mid_period_with_samples_in_flight_continue_bit_for_bit() {
    let d = secondary_design(true);
    for (period, delay) in [(0.01, 0.025), (0.0, 0.005)] {
        let mut i = started(&d, period, delay, &[]);
        // 15.3 ms: samples 0 and 1 taken, none received (first arrival at 25 ms)
        run(&mut i, 1e-4, 153);
        if let Exchange::Sampled(s) = &i.data.exchange {
            assert_eq!((s.next, s.pending.len()), (2, 2));
        }
        let t_snap = i.time();
        let handle = i.get_fmu_state(None).unwrap();
        let bytes = i
            .serialize_fmu_state(Function::SerializeFmuState, handle)
            .unwrap();
        let names = observed(&i);
        run(&mut i, 1e-4, 300);
        let straight = reals(&mut i, &names);
        // the handle, in the same instance
        i.set_fmu_state(handle).unwrap();
        run(&mut i, 1e-4, 300);
        assert_eq!(reals(&mut i, &names), straight);
        // the bytes, in a fresh instance
        let mut fresh = instance_of(&d);
        let restored = fresh.deserialize_fmu_state(&bytes).unwrap();
        fresh.set_fmu_state(restored).unwrap();
        assert_eq!(fresh.time(), t_snap);
        run(&mut fresh, 1e-4, 300);
        assert_eq!(reals(&mut fresh, &names), straight, "({period}, {delay})");
        // flipped bytes and truncations are refused
        for at in (0..bytes.len()).step_by(7) {
            let mut bad = bytes.clone();
            bad[at] ^= 0x10;
            assert!(fresh.deserialize_fmu_state(&bad).is_err(), "byte {at}");
        }
        for len in (0..bytes.len()).step_by(11) {
            assert!(fresh.deserialize_fmu_state(&bytes[..len]).is_err());
        }
        // fmi2Reset starts the exchange afresh: the same run again
        i.reset().unwrap();
        assert_eq!(i.data.exchange, Exchange::Continuous);
        start(&mut i, period, delay, &[]);
        run(&mut i, 1e-4, 453);
        assert_eq!(reals(&mut i, &names), straight);
    }
}

/// The held neighbour values are locals: the sample received last (sampled), y(t − τ)
/// (delayed), I_pu itself (continuous).
#[test]
fn y_hat_shows_what_the_neighbours_hold() {
    let d = secondary_design(true);
    let mut i = started(&d, 0.01, 0.0, &[]);
    let ids = ["DG1", "DG2", "DG3", "DG4"];
    let y_hat: Vec<String> = ids.iter().map(|g| format!("{g}.y_hat")).collect();
    let i_pu: Vec<String> = ids.iter().map(|g| format!("{g}.I_pu")).collect();
    run(&mut i, 1e-3, 10); // 10 ms: a sample taken and received now
    let at_sample = reals(&mut i, &i_pu);
    assert_eq!(reals(&mut i, &y_hat), at_sample);
    run(&mut i, 1e-3, 3);
    assert_eq!(reals(&mut i, &y_hat), at_sample, "held between samples");
    assert_ne!(reals(&mut i, &i_pu), at_sample);
    let mut c = started(&d, 0.0, 0.0, &[]);
    run(&mut c, 1e-3, 13);
    assert_eq!(reals(&mut c, &y_hat), reals(&mut c, &i_pu));
}

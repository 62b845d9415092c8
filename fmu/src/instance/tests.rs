//! The instance as an importer drives it: every method against its phase mask, refused
//! calls that change nothing, debug categories, held steps, the parameters (plant data,
//! converter limits, anti-windup), the start state, FMU states and `envelope.inside`.

use super::*;
use crate::model::tests::{design, grid};

fn instance() -> Instance {
    let text = design(&grid("paper-4dg.json"), 2.0).to_json_pretty();
    let guid = Instance::guid_of(&text, "d.json").unwrap();
    Instance::new("test", &text, "d.json", &guid).unwrap()
}

/// Drive a new instance into `phase` through legal calls (None: not reachable).
fn in_phase(phase: Phase) -> Option<Instance> {
    let mut inst = instance();
    let run = |f: &mut Instance| -> Result<(), FmiError> {
        match phase {
            Phase::Instantiated => Ok(()),
            Phase::InitializationMode => f.enter_initialization_mode(),
            Phase::StepComplete | Phase::StepFailed | Phase::Terminated | Phase::Error => {
                f.enter_initialization_mode()?;
                f.exit_initialization_mode()?;
                match phase {
                    Phase::StepFailed => {
                        // a load the model cannot integrate: the step is discarded
                        let vr = f.table().by_name("DG1.load.P").unwrap().value_reference;
                        f.set::<Real>(&[vr], &[1e300])?;
                        assert!(f.do_step(0.0, 1e-3).is_err());
                        Ok(())
                    }
                    Phase::Terminated => f.terminate(),
                    Phase::Error => {
                        let result = f.do_step(5.0, 1e-3);
                        let (status, _) = f.conclude(result);
                        assert_eq!(status, Status::Error);
                        Ok(())
                    }
                    _ => Ok(()),
                }
            }
            Phase::StepCanceled | Phase::Fatal => Err(FmiError::BadStep { h: 0.0 }),
        }
    };
    run(&mut inst).ok()?;
    assert_eq!(inst.phase(), phase);
    inst.take_log();
    Some(inst)
}

type Call = fn(&mut Instance) -> Result<(), FmiError>;

/// One call of each guarded method, with arguments that are valid in a phase that
/// allows it.
fn calls() -> Vec<(Function, Call)> {
    vec![
        (Function::SetDebugLogging, |i| {
            i.set_debug_logging(true, &[])
        }),
        (Function::SetupExperiment, |i| {
            i.setup_experiment(None, 0.0, None)
        }),
        (Function::EnterInitializationMode, |i| {
            i.enter_initialization_mode()
        }),
        (Function::ExitInitializationMode, |i| {
            i.exit_initialization_mode()
        }),
        (Function::Terminate, |i| i.terminate()),
        (Function::Reset, |i| i.reset()),
        (Function::GetReal, |i| i.get::<Real>(&[0], &mut [0.0])),
        (Function::GetInteger, |i| i.get::<Integer>(&[], &mut [])),
        (Function::GetBoolean, |i| i.get::<Boolean>(&[], &mut [])),
        (Function::GetString, |i| i.get_string(&[]).map(|_| ())),
        (Function::SetReal, |i| i.set::<Real>(&[0], &[1.0])),
        (Function::SetInteger, |i| i.set::<Integer>(&[], &[])),
        (Function::SetBoolean, |i| i.set::<Boolean>(&[], &[])),
        (Function::SetString, |i| i.set_string(&[])),
        (Function::GetFmuState, |i| i.get_fmu_state(None).map(|_| ())),
        (Function::DoStep, |i| {
            let t = i.time();
            i.do_step(t, 1e-4)
        }),
        (Function::CancelStep, |i| i.cancel_step()),
        (Function::GetRealStatus, |i| {
            i.last_successful_time().map(|_| ())
        }),
        (Function::GetBooleanStatus, |i| {
            i.terminated_status().map(|_| ())
        }),
    ]
}

/// Every guarded method in every reachable phase, without the C shell: a call the mask
/// forbids is `IllegalCall` naming function and phase and moves the instance to
/// `error`; an allowed one succeeds.
#[test]
fn every_method_obeys_its_mask_in_every_phase() {
    let mut cells = 0;
    for phase in Phase::ALL {
        for (function, call) in calls() {
            let Some(mut inst) = in_phase(phase) else {
                continue;
            };
            let result = call(&mut inst);
            if function.allowed_in(phase) {
                assert!(result.is_ok(), "{} in {phase}: {result:?}", function.name());
            } else {
                let e = result.unwrap_err();
                assert_eq!(
                    e,
                    FmiError::IllegalCall {
                        function: function.name(),
                        phase
                    },
                    "{} in {phase}",
                    function.name()
                );
                let (status, _) = inst.conclude::<()>(Err(e));
                assert_eq!((status, inst.phase()), (Status::Error, Phase::Error));
                let log = inst.take_log();
                assert_eq!(log.len(), 1);
                assert_eq!(
                    log[0].message,
                    format!(
                        "{}: illegal call sequence: not allowed in state {phase}",
                        function.name()
                    )
                );
            }
            cells += 1;
        }
    }
    assert_eq!(cells, 6 * calls().len());
}

#[test]
fn unsupported_functions_check_the_phase_first() {
    let mut inst = instance();
    let e = inst
        .unsupported(Function::GetStatus, "never pending")
        .unwrap_err();
    assert!(matches!(e, FmiError::IllegalCall { .. }), "{e}");
    let mut inst = in_phase(Phase::StepComplete).unwrap();
    let e = inst
        .unsupported(Function::GetStatus, "never pending")
        .unwrap_err();
    assert_eq!(e.to_string(), "fmi2GetStatus: not supported: never pending");
    let e = inst
        .unsupported(Function::SetTime, "co-simulation only")
        .unwrap_err();
    assert!(matches!(e, FmiError::Unsupported { .. }), "{e}");
}

#[test]
fn a_refused_set_changes_nothing_and_fatal_is_final() {
    let mut inst = in_phase(Phase::StepComplete).unwrap();
    let (y, v_ref) = (
        inst.table().by_name("DG1.load.Y").unwrap().value_reference,
        inst.table().by_name("DG1.V_ref").unwrap().value_reference,
    );
    let mut before = [0.0; 2];
    inst.get::<Real>(&[y, v_ref], &mut before).unwrap();
    let e = inst.set::<Real>(&[y, v_ref], &[0.5, f64::NAN]).unwrap_err();
    assert_eq!(e.to_string(), "DG1.V_ref must be finite, got NaN");
    let mut after = [0.0; 2];
    inst.get::<Real>(&[y, v_ref], &mut after).unwrap();
    assert_eq!(before, after);
    inst.set_fatal("test".into());
    assert_eq!(inst.phase(), Phase::Fatal);
    let result = inst.reset();
    let (status, _) = inst.conclude(result);
    assert_eq!((status, inst.phase()), (Status::Error, Phase::Fatal));
}

/// With `loggingOn` only the status categories are sent; `logCalls` and `logStep` only
/// once named, and they stop when named again with logging off.
#[test]
fn debug_categories_are_sent_only_when_named() {
    let mut inst = in_phase(Phase::StepComplete).unwrap();
    inst.set_logging_on(true);
    let mut t = 0.0;
    let mut step = |inst: &mut Instance| {
        inst.log_call(|| "fmi2DoStep".to_string());
        inst.do_step(t, 1e-4).unwrap();
        t += 1e-4;
        inst.take_log()
    };
    for _ in 0..100 {
        assert_eq!(step(&mut inst), vec![]);
    }
    inst.set_debug_logging(true, &[]).unwrap();
    assert_eq!(step(&mut inst), vec![]);
    inst.set_debug_logging(true, &["logStep"]).unwrap();
    let log = step(&mut inst);
    assert_eq!(log.len(), 1);
    assert_eq!(log[0].category, LogCategory::Step);
    inst.set_debug_logging(true, &["logCalls", "logStep"])
        .unwrap();
    let log = step(&mut inst);
    let categories: Vec<_> = log.iter().map(|r| r.category).collect();
    assert_eq!(categories, [LogCategory::Calls, LogCategory::Step]);
    inst.set_debug_logging(false, &["logStep"]).unwrap();
    let categories: Vec<_> = step(&mut inst).iter().map(|r| r.category).collect();
    assert_eq!(categories, [LogCategory::Calls]);
    inst.set_debug_logging(false, &[]).unwrap();
    assert_eq!(step(&mut inst), vec![]);
    // a status category is sent with logging off
    let result = inst.do_step(0.0, -1.0);
    let (status, _) = inst.conclude(result);
    assert_eq!(status, Status::Error);
    assert_eq!(inst.take_log()[0].category, LogCategory::Error);
}

/// Setting the values already held keeps the held step (the same bits as not setting
/// them); a changed value is never missed, even one set to its previous value again.
#[test]
fn repeated_sets_of_the_held_values_keep_the_held_step_and_changes_take_effect() {
    let vr = |inst: &Instance, name: &str| inst.table().by_name(name).unwrap().value_reference;
    let run = |changes: &[(usize, f64)], every_step: bool| {
        let mut inst = in_phase(Phase::StepComplete).unwrap();
        let (i, v) = (vr(&inst, "DG1.load.I"), vr(&inst, "DG1.V"));
        let mut load = 3.0;
        let mut out = Vec::new();
        for k in 0..40 {
            if let Some(&(_, x)) = changes.iter().find(|c| c.0 == k) {
                load = x;
                inst.set::<Real>(&[i], &[x]).unwrap();
            } else if every_step {
                inst.set::<Real>(&[i], &[load]).unwrap();
            }
            inst.do_step(k as f64 * 1e-3, 1e-3).unwrap();
            let mut x = [0.0];
            inst.get::<Real>(&[v], &mut x).unwrap();
            out.push(x[0].to_bits());
        }
        out
    };
    assert_eq!(run(&[], true), run(&[], false));
    let changed = run(&[(10, 5.0), (20, 3.0)], true);
    assert_eq!(changed, run(&[(10, 5.0), (20, 3.0)], false));
    let quiet = run(&[], false);
    assert_eq!(changed[..10], quiet[..10]);
    assert!(changed[10..].iter().zip(&quiet[10..]).all(|(a, b)| a != b));
}

/// The plant data are fixed parameters > 0: refused by name otherwise, settable until
/// initialization ends, and what the simulation uses.
#[test]
fn plant_data_are_fixed_positive_parameters() {
    let mut inst = instance();
    let vr = |inst: &Instance, name: &str| inst.table().by_name(name).unwrap().value_reference;
    for (name, value, want) in [
        ("DG1.R_t", 0.0, "DG1.R_t must be > 0, got 0"),
        ("L2.L", -1e-3, "L2.L must be > 0, got -0.001"),
        ("DG3.C_t", f64::NAN, "DG3.C_t must be finite, got NaN"),
        ("L1.R", f64::INFINITY, "L1.R must be finite, got inf"),
    ] {
        let e = inst.set::<Real>(&[vr(&inst, name)], &[value]).unwrap_err();
        assert_eq!(e.to_string(), want);
    }
    let lt = vr(&inst, "DG2.L_t");
    inst.set::<Real>(&[lt], &[0.02]).unwrap();
    inst.enter_initialization_mode().unwrap();
    inst.exit_initialization_mode().unwrap();
    let mut x = [0.0];
    inst.get::<Real>(&[lt], &mut x).unwrap();
    assert_eq!(x, [0.02]);
    assert_eq!(inst.data.params.plant.l_t[1], 0.02);
    let e = inst.set::<Real>(&[lt], &[0.03]).unwrap_err();
    assert!(matches!(e, FmiError::NotSettable { .. }), "{e}");
}

/// `init.steady_state`: true (the default) starts in the design's equilibrium — visible
/// in initialization mode already — false from V0, I_t0, I0; a loop without a steady
/// state is refused at fmi2ExitInitializationMode with the reason.
#[test]
fn the_start_state_follows_init_steady_state() {
    let vr = |inst: &Instance, name: &str| inst.table().by_name(name).unwrap().value_reference;
    let read = |inst: &mut Instance, names: &[&str]| {
        let vrs: Vec<u32> = names.iter().map(|n| vr(inst, n)).collect();
        let mut x = vec![0.0; vrs.len()];
        inst.get::<Real>(&vrs, &mut x).unwrap();
        x
    };
    let names = ["DG1.V", "DG4.I_t", "L2.I", "DG3.u"];
    let mut inst = instance();
    let eq = inst.design.equilibrium.clone();
    let want = [eq.v_ref[0], eq.i_t[3], eq.i_line[1], eq.u_s[2]];
    inst.enter_initialization_mode().unwrap();
    let before = read(&mut inst, &names);
    inst.exit_initialization_mode().unwrap();
    let after = read(&mut inst, &names);
    for (k, w) in want.iter().enumerate() {
        assert!(
            (before[k] - w).abs() < 1e-12 * w.abs(),
            "{}: {} vs {w}",
            names[k],
            before[k]
        );
        assert_eq!(after[k], before[k]);
    }
    // false: the initial values (V0 = 0 …, u = u_S + kP (0 − V_r))
    let mut inst = instance();
    let flag = vr(&inst, "init.steady_state");
    inst.set::<Boolean>(&[flag], &[0]).unwrap();
    inst.enter_initialization_mode().unwrap();
    inst.exit_initialization_mode().unwrap();
    assert_eq!(read(&mut inst, &names[..3]), [0.0; 3]);
    let mut b = [1];
    inst.get::<Boolean>(&[flag], &mut b).unwrap();
    assert_eq!(b, [0]);
    // no steady state: refused at the end of initialization, naming why
    let mut inst = instance();
    let ki = vr(&inst, "DG2.kI");
    inst.set::<Real>(&[ki], &[0.0]).unwrap();
    inst.enter_initialization_mode().unwrap();
    let result = inst.exit_initialization_mode();
    let (status, _) = inst.conclude(result);
    assert_eq!((status, inst.phase()), (Status::Error, Phase::Error));
    let log = inst.take_log();
    assert!(log[0].message.starts_with("fmi2ExitInitializationMode: init.steady_state: no DC operating point: the DC equations are singular"), "{log:?}");
    assert!(
        log[0].message.contains("DG2.kI = 0 with layers.local on"),
        "{log:?}"
    );
}

#[test]
fn the_converter_limits_are_parameters_checked_by_name_and_limit_is_an_output() {
    let mut inst = instance();
    let vr = |i: &Instance, name: &str| i.table().by_name(name).unwrap().value_reference;
    let (v_in, i_max, enabled, limit) = (
        vr(&inst, "DG2.v_in"),
        vr(&inst, "DG3.i_max"),
        vr(&inst, "limits.enabled"),
        vr(&inst, "DG1.limit"),
    );
    for (vr, value, want) in [
        (v_in, 0.0, "DG2.v_in (strictly) must be >= 0, got 0"),
        (v_in, f64::NAN, "DG2.v_in must be finite, got NaN"),
        (i_max, -3.0, "DG3.i_max must be >= 0, got -3"),
    ] {
        let e = inst.set::<Real>(&[vr], &[value]).unwrap_err();
        assert_eq!(e.to_string(), want);
    }
    // limits the design's equilibrium cannot live with (its u_S, I_tE)
    let eq = inst.design.equilibrium.clone();
    for (vr, value, want) in [
        (
            v_in,
            eq.u_s[1] - 0.5,
            format!(
                "DG2.v_in (the design's equilibrium needs u_S = {0}) must be >= {0}",
                eq.u_s[1]
            ),
        ),
        (
            i_max,
            0.5 * eq.i_t[2],
            format!(
                "DG3.i_max (the design's equilibrium needs I_t = {0}) must be >= {0}",
                eq.i_t[2]
            ),
        ),
    ] {
        let e = inst.set::<Real>(&[vr], &[value]).unwrap_err();
        assert!(e.to_string().starts_with(&want), "{e}");
    }
    inst.enter_initialization_mode().unwrap();
    // the microgrid's defaults: 2.5 v_nominal, 1.5 I_rated
    let mut got = [0.0; 2];
    inst.get::<Real>(&[v_in, i_max], &mut got).unwrap();
    assert_eq!(got, [120.0, 1.5 * 700.0 / 48.0]);
    inst.set::<Real>(&[v_in], &[100.0]).unwrap();
    inst.set::<Boolean>(&[enabled], &[0]).unwrap();
    inst.exit_initialization_mode().unwrap();
    // fixed after initialization
    let e = inst.set::<Boolean>(&[enabled], &[1]).unwrap_err();
    assert!(matches!(e, FmiError::NotSettable { .. }), "{e}");
    let mut on = [1];
    inst.get::<Boolean>(&[enabled], &mut on).unwrap();
    assert_eq!(on, [0]);
    // ideal converters are never limited; with the limits and three times the rated
    // load at every DG (0.6 S: 32 A at 48 V against i_max <= 25 A) DG1 is
    // current-limited once the bus has charged (it sags to about 35 V)
    let mut code = [-1];
    inst.do_step(0.0, 5e-3).unwrap();
    inst.get::<Integer>(&[limit], &mut code).unwrap();
    assert_eq!(code, [0]);
    let mut limited = instance();
    let loads: Vec<u32> = (1..=4)
        .map(|i| vr(&limited, &format!("DG{i}.load.Y")))
        .collect();
    limited.enter_initialization_mode().unwrap();
    limited.exit_initialization_mode().unwrap();
    limited.set::<Real>(&loads, &[0.6; 4]).unwrap();
    limited.do_step(0.0, 0.2).unwrap();
    limited.get::<Integer>(&[limit], &mut code).unwrap();
    assert_eq!(code, [2]);
    let (mut current, mut bound) = ([0.0], [0.0]);
    limited
        .get::<Real>(&[vr(&limited, "DG1.I_t")], &mut current)
        .unwrap();
    limited
        .get::<Real>(&[vr(&limited, "DG1.i_max")], &mut bound)
        .unwrap();
    assert!(
        (current[0] - bound[0]).abs() < 1e-6,
        "DG1.I_t = {}",
        current[0]
    );
    let e = limited.set::<Integer>(&[limit], &[0]).unwrap_err();
    assert!(matches!(e, FmiError::NotSettable { .. }), "{e}");
}

/// `<DG>.T_aw` (s): start = the design's tracking times (here the rule), refused at 0,
/// tunable after initialization, and it acts: after a 0.2 s overload that limits DG1,
/// a slower tracking leaves DG1's integrator elsewhere.
#[test]
fn the_anti_windup_tracking_time_is_a_tunable_parameter_that_acts() {
    let vr = |i: &Instance, name: &str| i.table().by_name(name).unwrap().value_reference;
    let run = |t_aw: Option<f64>| {
        let mut inst = instance();
        let t = vr(&inst, "DG1.T_aw");
        let e = inst.set::<Real>(&[t], &[0.0]).unwrap_err();
        assert_eq!(e.to_string(), "DG1.T_aw (strictly) must be >= 0, got 0");
        let loads: Vec<u32> = (1..=4)
            .map(|i| vr(&inst, &format!("DG{i}.load.Y")))
            .collect();
        inst.enter_initialization_mode().unwrap();
        let mut start = [0.0];
        inst.get::<Real>(&[t], &mut start).unwrap();
        assert_eq!(start[0], inst.design.anti_windup_tracking()[0]);
        inst.exit_initialization_mode().unwrap();
        if let Some(x) = t_aw {
            inst.set::<Real>(&[t], &[x]).unwrap();
        }
        inst.set::<Real>(&loads, &[0.6; 4]).unwrap();
        inst.do_step(0.0, 0.2).unwrap();
        let mut v = [0.0];
        inst.get::<Real>(&[vr(&inst, "DG1.v")], &mut v).unwrap();
        v[0]
    };
    let (rule, slow) = (run(None), run(Some(0.5)));
    assert!((rule - slow).abs() > 1e-6, "{rule} vs {slow}");
}

#[test]
fn fmu_states_restore_the_instance_and_foreign_handles_are_refused() {
    let mut inst = in_phase(Phase::StepComplete).unwrap();
    let h = inst.get_fmu_state(None).unwrap();
    let bytes = inst
        .serialize_fmu_state(Function::SerializeFmuState, h)
        .unwrap();
    let outputs = |i: &mut Instance| {
        let mut v = [0.0];
        let vr = i.table().by_name("DG1.V").unwrap().value_reference;
        i.get::<Real>(&[vr], &mut v).unwrap();
        v[0]
    };
    inst.do_step(0.0, 1e-3).unwrap();
    let stepped = outputs(&mut inst);
    inst.set_fmu_state(h).unwrap();
    assert_eq!(inst.time(), 0.0);
    inst.do_step(0.0, 1e-3).unwrap();
    assert_eq!(outputs(&mut inst).to_bits(), stepped.to_bits());
    let restored = inst.deserialize_fmu_state(&bytes).unwrap();
    inst.set_fmu_state(restored).unwrap();
    assert_eq!(inst.time(), 0.0);
    assert_eq!(inst.n_fmu_states(), 2);
    inst.free_fmu_state(h).unwrap();
    let e = inst.set_fmu_state(h).unwrap_err();
    assert!(matches!(e, FmiError::UnknownFmuState { .. }), "{e}");
    let mut other = instance();
    let e = other.set_fmu_state(restored).unwrap_err();
    assert!(matches!(e, FmiError::UnknownFmuState { .. }), "{e}");
}

/// `envelope.inside` follows the design's certified box (not the requested envelope
/// when a smaller one is certified) for the inputs held over each step, and each
/// crossing is one `logEnvelope` line naming the DG, even with logging off.
#[test]
fn envelope_inside_follows_the_certified_box_and_logs_each_crossing() {
    let m = grid("paper-4dg.json");
    let mut doc: serde_json::Value =
        serde_json::from_str(&design(&m, 2.0).to_json_pretty()).unwrap();
    let y: Vec<f64> = m.dgs.iter().map(|d| d.load.conductance()).collect();
    let scaled = |f: f64| y.iter().map(|v| v * f).collect::<Vec<f64>>();
    doc["robust"] = serde_json::json!({
        "holds": true, "fraction": 0.5, "d": [1.0, 1.0, 1.0, 1.0], "gamma": 3.0,
        "lmi_min_eig": 1e-6,
        "envelope": {"g_lo": scaled(0.0), "g_hi": scaled(2.0), "source": "file"},
        "certified_box": {"g_lo": scaled(0.5), "g_hi": scaled(1.5)},
    });
    let text = doc.to_string();
    let guid = Instance::guid_of(&text, "d.json").unwrap();
    let mut inst = Instance::new("test", &text, "d.json", &guid).unwrap();
    let var = |inst: &Instance, name: &str| inst.table().by_name(name).unwrap().value_reference;
    let inside = var(&inst, "envelope.inside");
    let (y2, p2) = (var(&inst, "DG2.load.Y"), var(&inst, "DG2.load.P"));
    // before initialization ends the output follows the inputs as they are set
    let read = |inst: &mut Instance| {
        let mut b = [0];
        inst.get::<Boolean>(&[inside], &mut b).unwrap();
        b[0] != 0
    };
    inst.enter_initialization_mode().unwrap();
    inst.set::<Real>(&[p2], &[-1.0]).unwrap();
    assert!(!read(&mut inst));
    inst.set::<Real>(&[p2], &[0.0]).unwrap();
    assert!(read(&mut inst));
    inst.exit_initialization_mode().unwrap();
    assert_eq!(inst.take_log(), vec![]);
    let mut t = 0.0;
    // (DG2's Y, DG2's P, inside?) held over 3 steps each
    let v_min2 = m.v_min * m.v_min;
    let cases = [
        (y[1], 0.0, true),
        (1.7 * y[1], 0.0, false), // inside the requested envelope, not the certified box
        (1.4 * y[1], 0.0, true),
        (y[1], 0.4 * y[1] * v_min2, true),  // g(v_min) = 0.6 Y
        (y[1], 0.6 * y[1] * v_min2, false), // g(v_min) = 0.4 Y < 0.5 Y
        (y[1], -1.0, false),                // an injection: the certificate covers P >= 0 only
        (y[1], 0.0, true),
    ];
    let mut was = true;
    for (yv, pv, want) in cases {
        inst.set::<Real>(&[y2, p2], &[yv, pv]).unwrap();
        for k in 0..3 {
            inst.do_step(t, 1e-3).unwrap();
            t += 1e-3;
            assert_eq!(read(&mut inst), want, "Y = {yv}, P = {pv}");
            let log = inst.take_log();
            if k == 0 && want != was {
                assert_eq!(log.len(), 1, "{log:?}");
                assert_eq!(
                    (log[0].status, log[0].category),
                    (Status::Ok, LogCategory::Envelope)
                );
                let text = &log[0].message;
                assert_eq!(text.contains("DG2.load.P"), !want, "{text}");
            } else {
                assert_eq!(log, vec![], "Y = {yv}, P = {pv}, step {k}");
            }
        }
        was = want;
    }
}

use super::*;

fn req<'a>(subjects: &'a [Subject], pos: [f64; 3], target: [f64; 3]) -> MpcRequest<'a> {
    MpcRequest {
        state: MpcState {
            position_m: pos,
            ..Default::default()
        },
        target_m: target,
        previous_command: [0.0; 3],
        subjects,
        fence: ControlConfig::default().geofence(),
        disturbance_m_s2: [0.0; 3],
        max_speed_m_s: MpcConfig::default().max_speed_m_s,
    }
}

#[test]
fn at_target_commands_nothing() {
    let cfg = ControlConfig::default();
    let mut mpc = Mpc::new(&cfg);
    let plan = mpc
        .solve(&req(&[], [0.0, 0.0, 1.2], [0.0, 0.0, 1.2]))
        .unwrap();
    for v in plan.command {
        assert!(v.abs() < 1e-6, "{:?}", plan.command);
    }
    assert!(plan.max_slack < 1e-6);
}

#[test]
fn moves_towards_target_within_limits() {
    let cfg = ControlConfig::default();
    let mut mpc = Mpc::new(&cfg);
    let plan = mpc
        .solve(&req(&[], [0.0, 0.0, 1.0], [1.0, -0.5, 1.5]))
        .unwrap();
    assert!(plan.command[0] > 0.0 && plan.command[1] < 0.0 && plan.command[2] > 0.0);
    let max_tilt = cfg.limits.max_tilt_deg.to_radians();
    assert!(plan.command[0] <= max_tilt + 1e-12);
    assert!(plan.command[2] <= cfg.limits.max_vertical_speed_m_s + 1e-12);
    // The predicted trajectory obeys the model with these commands: the
    // first stage equals A·x0 + B·u0 per axis.
    let m = mpc.model();
    let x1 = m.step_xy([0.0, 0.0, 0.0], plan.command[0], 0.0);
    assert!((plan.predicted_positions_m[0][0] - x1[0]).abs() < 1e-6);
}

#[test]
fn plan_respects_fence_and_keep_out() {
    let cfg = ControlConfig::default();
    let fence = cfg.geofence();
    let mut mpc = Mpc::new(&cfg);
    // Target outside the fence and a subject whose keep-out blocks +y.
    let subjects = [Subject {
        floor_position_m: [0.0, 1.6],
        radius_m: 0.25,
    }];
    let mut r = req(&subjects, [0.0, 0.0, 1.2], [0.0, 3.0, 1.2]);
    r.state.velocity_m_s = [0.0, 0.8, 0.0];
    let plan = mpc.solve(&r).unwrap();
    let need = 0.25 + cfg.mpc.keep_out_m + cfg.mpc.tightening_m;
    for p in &plan.predicted_positions_m {
        let d = p[0].hypot(p[1] - 1.6);
        assert!(d >= need - 1e-5, "stage at {p:?} is {d} from the subject");
        assert!(p[1] <= fence.max_m[1] - cfg.mpc.tightening_m + 1e-5);
    }
}

#[test]
fn solver_is_reused_per_structure() {
    let cfg = ControlConfig::default();
    let mut mpc = Mpc::new(&cfg);
    mpc.set_solver_policy(SolverPolicy::ClarabelOnly);
    let one = [Subject {
        floor_position_m: [2.5, 0.0],
        radius_m: 0.2,
    }];
    for _ in 0..3 {
        mpc.solve(&req(&one, [0.0, 0.0, 1.0], [0.5, 0.0, 1.0]))
            .unwrap();
    }
    assert_eq!(mpc.rebuilds, 1);
    mpc.solve(&req(&[], [0.0, 0.0, 1.0], [0.5, 0.0, 1.0]))
        .unwrap();
    assert_eq!(mpc.rebuilds, 2);
}

#[test]
fn nan_is_rejected() {
    let mut mpc = Mpc::new(&ControlConfig::default());
    let e = mpc
        .solve(&req(&[], [f64::NAN, 0.0, 1.0], [0.0, 0.0, 1.0]))
        .unwrap_err();
    assert_eq!(
        e,
        MpcError::NonFinite {
            field: "state.position_m"
        }
    );
}

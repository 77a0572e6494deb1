//! Tests of the GRBL driver: report parsing, and the driver against the simulated controller.

use super::*;
use crate::devsim::{GrblSim, GrblSimConfig, SimFault};

const SPD: f64 = 40.0;

fn config() -> GrblSimConfig {
    GrblSimConfig {
        steps_per_degree: SPD as f32,
        max_rate: 36_000.0,
        homing_seek: 36_000.0,
        ..Default::default()
    }
}

fn options() -> GrblOptions {
    GrblOptions {
        reply_timeout: Duration::from_millis(300),
        banner_timeout: Duration::from_millis(200),
        poll_interval: Duration::from_millis(10),
        homing_timeout: Duration::from_secs(3),
        ..Default::default()
    }
}

fn open(sim: &GrblSim, opts: GrblOptions) -> GrblDriver {
    GrblDriver::open(sim.path().to_str().unwrap(), 115_200, opts).unwrap()
}

/// The angle a target quantised to whole steps reaches.
fn quantised(theta: f64) -> f64 {
    let steps = (wrap(theta).to_degrees() * SPD).round();
    wrap((steps / SPD).to_radians())
}

#[test]
fn parses_status_reports() {
    let mut wco = [0.0; 3];
    let r = parse_report(
        "<Idle|MPos:45.000,0.000,0.000|FS:0,0|WCO:1.000,0.000,0.000>",
        &mut wco,
    )
    .unwrap();
    assert_eq!(
        r,
        Report {
            state: "Idle".into(),
            x: 45.0
        }
    );
    assert_eq!(wco, [1.0, 0.0, 0.0]);
    let r = parse_report("<Hold:0|WPos:44.000,0.000,0.000|FS:0,0>", &mut wco).unwrap();
    assert_eq!(
        r,
        Report {
            state: "Hold".into(),
            x: 45.0
        }
    );
    assert_eq!(parse_report("ok", &mut wco), None);
    assert_eq!(parse_report("<Idle|FS:0,0>", &mut wco), None);
    assert_eq!(parse_report("<Idle|MPos:1.0,x,0|FS:0,0>", &mut wco), None);
}

#[test]
fn wraps_angles_into_one_turn() {
    assert_eq!(wrap(TAU + 0.25), 0.25 + TAU - TAU);
    assert!((wrap(-0.25) - (TAU - 0.25)).abs() < 1e-12);
    assert_eq!(wrap(-1e-18), 0.0);
    assert_eq!(wrap(0.0), 0.0);
}

#[test]
fn handshake_wakes_resets_and_reads_settings() {
    let sim = GrblSim::spawn(config()).unwrap();
    let driver = open(&sim, options());
    let info = driver.info();
    assert!(info.banner.starts_with("Grbl 1.1h"), "{}", info.banner);
    assert_eq!(info.steps_per_degree, SPD);
    assert_eq!(info.max_rate, 36_000.0);
    assert!(!info.homing && !info.soft_limits);
    // The controller answered the wake-up without a banner, so the driver soft-reset it.
    assert_eq!(sim.resets().unwrap(), 1);
}

#[test]
fn moves_wrap_and_quantise_to_whole_steps() {
    let sim = GrblSim::spawn(config()).unwrap();
    let mut driver = open(&sim, options());
    for theta in [1.0, 3.0, 6.0, 0.1, -0.5, TAU + 0.25, 1e-4] {
        let reached = driver.execute(0, 0, theta).unwrap();
        let expected = quantised(theta);
        assert!(
            (reached - expected).abs() < 1e-9,
            "theta {theta}: reached {reached}, expected {expected}"
        );
        let steps = (wrap(theta).to_degrees() * SPD).round() as i64;
        assert_eq!(sim.x_steps().unwrap(), steps % 14_400, "theta {theta}");
    }
    assert!((driver.pose().unwrap() - quantised(1e-4)).abs() < 1e-9);
}

#[test]
fn polls_until_a_slow_move_finishes() {
    let sim = GrblSim::spawn(config()).unwrap();
    let mut driver = open(
        &sim,
        GrblOptions {
            feed: Some(18_000.0),
            ..options()
        },
    );
    let start = Instant::now();
    let reached = driver.execute(0, 0, std::f64::consts::FRAC_PI_2).unwrap();
    let took = start.elapsed().as_secs_f64();
    assert!((reached - std::f64::consts::FRAC_PI_2).abs() < 1e-9);
    // 90 degrees at 300 degrees per second.
    assert!(took >= 0.29, "returned after {took} s");
}

#[test]
fn error_replies_carry_grbls_meaning() {
    let sim = GrblSim::spawn(config()).unwrap();
    let mut driver = open(&sim, options());
    let e = driver
        .command("G2 X1", Duration::from_millis(300))
        .unwrap_err();
    assert_eq!(e.fault, Fault::Device, "{e}");
    assert!(
        e.message
            .contains("error:20 (unsupported or invalid g-code command"),
        "{e}"
    );
    let e = driver
        .command("$H", Duration::from_millis(300))
        .unwrap_err();
    assert!(
        e.message.contains("error:5 (homing cycle is not enabled"),
        "{e}"
    );
    // The driver still works afterwards.
    assert!((driver.execute(0, 0, 1.0).unwrap() - quantised(1.0)).abs() < 1e-9);
}

#[test]
fn soft_limits_refuse_targets_before_sending() {
    let sim = GrblSim::spawn(GrblSimConfig {
        soft_limits: true,
        homing: true,
        max_travel: 270.0,
        ..config()
    })
    .unwrap();
    let mut plain = open(
        &sim,
        GrblOptions {
            home: true,
            ..options()
        },
    );
    let e = plain.execute(0, 0, 1.0).unwrap_err();
    assert_eq!(e.fault, Fault::Limit, "{e}");
    assert!(e.message.contains("option reverse"), "{e}");
    drop(plain);
    let mut driver = open(
        &sim,
        GrblOptions {
            home: true,
            reverse: true,
            ..options()
        },
    );
    assert_eq!(sim.homings().unwrap(), 2);
    assert!((driver.execute(0, 0, 1.0).unwrap() - quantised(1.0)).abs() < 1e-9);
    let here = sim.x_steps().unwrap();
    assert_eq!(here, -(1.0f64.to_degrees() * SPD).round() as i64);
    let e = driver.execute(1, 0, 5.0).unwrap_err();
    assert_eq!(e.fault, Fault::Limit, "{e}");
    assert_eq!(sim.x_steps().unwrap(), here);
}

#[test]
fn a_hard_limit_alarm_is_a_limit_fault_and_the_next_move_recovers() {
    let sim = GrblSim::spawn(config()).unwrap();
    let mut driver = open(&sim, options());
    let resets = sim.resets().unwrap();
    sim.inject(SimFault::HitLimit).unwrap();
    let e = driver.execute(0, 0, 2.0).unwrap_err();
    assert_eq!(e.fault, Fault::Limit, "{e}");
    assert!(e.message.contains("ALARM:1"), "{e}");
    let reached = driver.execute(1, 0, 2.0).unwrap();
    assert!((reached - quantised(2.0)).abs() < 1e-9);
    assert_eq!(sim.resets().unwrap(), resets + 1);
}

#[test]
fn homing_and_alarm_at_power_up() {
    let sim = GrblSim::spawn(GrblSimConfig {
        homing: true,
        ..config()
    })
    .unwrap();
    // Without homing the driver unlocks the alarm the controller starts in.
    let mut driver = open(&sim, options());
    assert_eq!(sim.homings().unwrap(), 0);
    assert!((driver.execute(0, 0, 0.5).unwrap() - quantised(0.5)).abs() < 1e-9);
    drop(driver);
    let mut driver = open(
        &sim,
        GrblOptions {
            home: true,
            ..options()
        },
    );
    assert_eq!(sim.homings().unwrap(), 1);
    // Homing leaves the table at -$27 (pull-off, 1 degree).
    assert!((driver.pose().unwrap() - quantised((-1.0f64).to_radians())).abs() < 1e-9);
}

#[test]
fn work_position_reports_are_converted_to_machine_positions() {
    let sim = GrblSim::spawn(GrblSimConfig {
        report_mpos: false,
        ..config()
    })
    .unwrap();
    let mut driver = open(&sim, options());
    driver
        .command("G92 X10", Duration::from_millis(300))
        .unwrap();
    let reached = driver.execute(0, 0, 1.0).unwrap();
    assert!((reached - quantised(1.0)).abs() < 1e-9, "{reached}");
}

#[test]
fn a_missing_ok_times_out_and_the_next_call_resynchronises() {
    let sim = GrblSim::spawn(config()).unwrap();
    let mut driver = open(&sim, options());
    sim.inject(SimFault::DropReplies(1)).unwrap();
    let e = driver.execute(0, 0, 1.0).unwrap_err();
    assert_eq!(e.fault, Fault::Timeout, "{e}");
    assert!((driver.execute(1, 0, 1.5).unwrap() - quantised(1.5)).abs() < 1e-9);
}

#[test]
fn a_disconnect_is_reported_and_the_driver_recovers_after_the_replug() {
    let sim = GrblSim::spawn(config()).unwrap();
    let mut driver = open(&sim, options());
    driver.execute(0, 0, 1.0).unwrap();
    sim.inject(SimFault::Disconnect {
        down: Duration::from_millis(300),
    })
    .unwrap();
    let e = driver.execute(1, 0, 2.0).unwrap_err();
    assert_eq!(e.fault, Fault::Disconnected, "{e}");
    let e = driver.execute(2, 0, 2.0).unwrap_err();
    assert_eq!(e.fault, Fault::Disconnected, "{e}");
    std::thread::sleep(Duration::from_millis(400));
    // The controller powered up again (position 0) and the driver reconnected.
    assert!((driver.execute(3, 0, 2.0).unwrap() - quantised(2.0)).abs() < 1e-9);
}

#[test]
fn two_drivers_cannot_open_the_same_port() {
    let sim = GrblSim::spawn(config()).unwrap();
    let _first = open(&sim, options());
    let e = GrblDriver::open(sim.path().to_str().unwrap(), 115_200, options())
        .err()
        .unwrap();
    assert_eq!(e.fault, Fault::Device, "{e}");
    assert!(e.message.contains("in use"), "{e}");
}

#[test]
fn rejects_bad_options() {
    let e = GrblDriver::open(
        "/nonexistent",
        115_200,
        GrblOptions {
            feed: Some(0.0),
            ..options()
        },
    )
    .err()
    .unwrap();
    assert!(e.message.contains("feed = 0"), "{e}");
    let sim = GrblSim::spawn(config()).unwrap();
    let e = GrblDriver::open(
        sim.path().to_str().unwrap(),
        115_200,
        GrblOptions {
            home: true,
            ..options()
        },
    )
    .err()
    .unwrap();
    assert!(e.message.contains("$22=1"), "{e}");
}

mod fuzz {
    use super::*;
    use proptest::prelude::*;

    /// Status reports with their fields garbled.
    fn report_line() -> impl Strategy<Value = String> {
        prop_oneof![
            "<(Idle|Run|Hold:0|Alarm|Home|Jog|)(\\|(MPos|WPos|WCO|FS|Ov|Pn):[-0-9.,eEnaif]{0,24}){0,4}>",
            "[<>|:,.0-9A-Za-z\\-]{0,40}",
            any::<String>(),
        ]
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(crate::fuzz_cases(1024)))]

        /// Any line gives no report or one with a finite position, and never a non-finite
        /// work offset; nothing panics.
        #[test]
        fn fuzz_status_reports_parse_to_finite_positions(line in report_line()) {
            let mut wco = [0.0; 3];
            if let Some(report) = parse_report(&line, &mut wco) {
                prop_assert!(report.x.is_finite(), "{} from {:?}", report.x, line);
            }
            prop_assert!(wco.iter().all(|v| v.is_finite()), "{:?} from {:?}", wco, line);
        }
    }

    #[test]
    fn a_non_finite_position_is_no_report() {
        let mut wco = [0.0; 3];
        assert!(parse_report("<Idle|MPos:nan,0,0>", &mut wco).is_none());
        assert!(parse_report("<Idle|WPos:1,0,0|WCO:inf,0,0>", &mut wco).is_none());
        assert_eq!(wco, [0.0; 3]);
    }
}

//! Tests of the PTU driver: reply parsing, and the driver against the simulated unit.

use super::*;
use crate::devsim::{PtuSim, PtuSimConfig, SimFault};
use std::time::Instant;

const RES: f64 = 185.1428 * RAD_PER_ARCSEC;

fn sim() -> PtuSim {
    PtuSim::spawn(PtuSimConfig {
        max_speed: 50_000,
        reset_speed: 50_000,
        ..Default::default()
    })
    .unwrap()
}

fn options(steps_per_s: f64) -> PtuOptions {
    PtuOptions {
        reply_timeout: Duration::from_millis(300),
        speed: Some(steps_per_s * RES),
        reset_timeout: Duration::from_secs(5),
    }
}

fn open(sim: &PtuSim, steps_per_s: f64) -> PtuDriver {
    PtuDriver::open(sim.path().to_str().unwrap(), 9600, options(steps_per_s)).unwrap()
}

#[test]
fn parses_terse_verbose_echoed_and_marked_lines() {
    assert_eq!(
        parse_line("* 185.1428").reply,
        Some(Reply::Ok("185.1428".into()))
    );
    assert_eq!(parse_line("*").reply, Some(Reply::Ok(String::new())));
    let echoed = parse_line("PP * Current Pan position is 12");
    assert_eq!(
        echoed.reply,
        Some(Reply::Ok("Current Pan position is 12".into()))
    );
    assert_eq!(first_number("Current Pan position is 12"), Some(12.0));
    assert_eq!(
        first_number("185.1428 seconds arc per Pan position"),
        Some(185.1428)
    );
    let err = parse_line("! Maximum allowable Pan position is 3090");
    assert_eq!(
        err.reply,
        Some(Reply::Error(
            "Maximum allowable Pan position is 3090".into()
        ))
    );
    assert!(err.hits.is_empty());
    let hit = parse_line("!P*");
    assert_eq!(hit.hits, vec!['P']);
    assert_eq!(hit.reply, Some(Reply::Ok(String::new())));
    let reset = parse_line("!T!T!P!P*");
    assert_eq!(reset.hits, vec!['T', 'T', 'P', 'P']);
    assert_eq!(parse_line("!P").reply, None);
    assert_eq!(parse_line("FT ").reply, None);
}

#[test]
fn handshake_reads_resolution_limits_and_sets_speed() {
    let sim = sim();
    let driver = open(&sim, 4000.0);
    let axis = driver.pan_axis();
    assert_eq!(axis.resolution, RES);
    assert_eq!((axis.min_steps, axis.max_steps), (-3090, 3090));
    assert_eq!(axis.speed, 4000.0);
    assert_eq!(sim.pan_speed().unwrap(), 4000);
    assert!(driver.describe().starts_with("ptu:"));
}

#[test]
fn moves_convert_radians_to_steps_exactly_and_await_slow_motion() {
    let sim = sim();
    let mut driver = open(&sim, 5000.0);
    for theta in [0.5, -1.2345, 0.0, 2.7] {
        let steps = (theta / RES).round() as i64;
        let before = sim.pan_position().unwrap();
        let start = Instant::now();
        let reached = driver.execute(1, 0, theta).unwrap();
        let took = start.elapsed().as_secs_f64();
        assert_eq!(reached, steps as f64 * RES, "theta {theta}");
        assert_eq!(sim.pan_position().unwrap(), steps);
        // The driver waited for the motion: distance / speed at least.
        let travel = (steps - before).abs() as f64 / 5000.0;
        assert!(
            took >= travel * 0.95,
            "move of {travel} s returned after {took} s"
        );
    }
    assert_eq!(driver.pose().unwrap(), (2.7 / RES).round() * RES);
}

#[test]
fn refuses_targets_beyond_the_queried_limits_without_sending() {
    let sim = sim();
    let mut driver = open(&sim, 20_000.0);
    driver.execute(0, 0, 0.3).unwrap();
    let here = sim.pan_position().unwrap();
    let beyond = 3091.0 * RES;
    let e = driver.execute(1, 0, beyond).unwrap_err();
    assert_eq!(e.fault, Fault::Limit, "{e}");
    assert!(e.message.contains("outside the unit's limits"), "{e}");
    assert_eq!(
        driver.execute(2, 0, f64::NAN).unwrap_err().fault,
        Fault::Limit
    );
    assert_eq!(sim.pan_position().unwrap(), here);
    // The edge itself is allowed.
    assert_eq!(driver.execute(3, 0, 3090.0 * RES).unwrap(), 3090.0 * RES);
}

#[test]
fn a_limit_hit_is_a_limit_fault_and_the_unit_is_reset_before_the_next_move() {
    let sim = sim();
    let mut driver = open(&sim, 20_000.0);
    sim.inject(SimFault::HitLimit).unwrap();
    let e = driver.execute(0, 0, 1.0).unwrap_err();
    assert_eq!(e.fault, Fault::Limit, "{e}");
    assert!(e.message.contains("pan axis hit its limit switch"), "{e}");
    assert_eq!(sim.resets().unwrap(), 0);
    let reached = driver.execute(1, 0, 1.0).unwrap();
    assert_eq!(sim.resets().unwrap(), 1);
    assert_eq!(reached, (1.0 / RES).round() * RES);
}

#[test]
fn device_error_replies_are_device_faults() {
    let sim = sim();
    // The simulated unit bounds the speed at 50 000 positions/s.
    let e = PtuDriver::open(sim.path().to_str().unwrap(), 9600, options(60_000.0))
        .err()
        .unwrap();
    assert_eq!(e.fault, Fault::Device, "{e}");
    assert!(
        e.message.contains("Pan speed cannot exceed 50000 pos/sec"),
        "{e}"
    );
}

#[test]
fn a_missing_reply_times_out_and_the_next_call_resynchronises() {
    let sim = sim();
    let mut driver = open(&sim, 20_000.0);
    sim.inject(SimFault::DropReplies(1)).unwrap();
    let start = Instant::now();
    let e = driver.execute(0, 0, 0.4).unwrap_err();
    assert_eq!(e.fault, Fault::Timeout, "{e}");
    assert!(start.elapsed() >= Duration::from_millis(290));
    assert_eq!(
        driver.execute(1, 0, 0.4).unwrap(),
        (0.4 / RES).round() * RES
    );
}

#[test]
fn a_disconnect_is_reported_and_the_driver_recovers_when_the_unit_returns() {
    let sim = sim();
    let mut driver = open(&sim, 20_000.0);
    driver.execute(0, 0, 0.2).unwrap();
    sim.inject(SimFault::Disconnect {
        down: Duration::from_millis(300),
    })
    .unwrap();
    let e = driver.execute(1, 0, 0.3).unwrap_err();
    assert_eq!(e.fault, Fault::Disconnected, "{e}");
    let e = driver.execute(2, 0, 0.3).unwrap_err();
    assert_eq!(e.fault, Fault::Disconnected, "{e}");
    std::thread::sleep(Duration::from_millis(400));
    assert_eq!(
        driver.execute(3, 0, 0.3).unwrap(),
        (0.3 / RES).round() * RES
    );
}

#[test]
fn two_drivers_cannot_open_the_same_port() {
    let sim = sim();
    let _first = open(&sim, 20_000.0);
    let e = PtuDriver::open(sim.path().to_str().unwrap(), 9600, options(20_000.0))
        .err()
        .unwrap();
    assert_eq!(e.fault, Fault::Device, "{e}");
    assert!(e.message.contains("in use"), "{e}");
}

#[test]
fn stopping_the_simulator_removes_its_port() {
    let sim = sim();
    let path = sim.path().to_path_buf();
    assert!(std::fs::symlink_metadata(&path).is_ok());
    sim.stop().unwrap();
    assert!(std::fs::symlink_metadata(&path).is_err());
    assert!(!path.parent().unwrap().exists());
}

#[test]
fn rejects_bad_options() {
    let e = PtuDriver::open(
        "/nonexistent",
        9600,
        PtuOptions {
            speed: Some(-1.0),
            ..Default::default()
        },
    )
    .err()
    .unwrap();
    assert!(e.message.contains("speed = -1"), "{e}");
    let e = PtuDriver::open("/nonexistent/tty", 9600, PtuOptions::default())
        .err()
        .unwrap();
    assert_eq!(e.fault, Fault::Disconnected, "{e}");
}

mod fuzz {
    use super::*;
    use proptest::prelude::*;

    /// Real replies, garbled: characters of the protocol and beyond in any order.
    fn reply_line() -> impl Strategy<Value = String> {
        prop_oneof![
            "[*! PTpt0-9.\\-+eEnaifINAF\r\t]{0,24}",
            "(\\* |! |!P|!T)?(Current Pan position is |Illegal|)[-0-9.eE ]{0,12}",
            any::<String>(),
        ]
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(crate::fuzz_cases(1024)))]

        /// Any line gives markers and at most one reply, and any number read from a reply
        /// is finite; nothing panics.
        #[test]
        fn fuzz_reply_lines_parse_to_finite_numbers(line in reply_line()) {
            let parsed = parse_line(&line);
            prop_assert!(parsed.hits.iter().all(|c| matches!(c, 'P' | 'T')));
            if let Some(Reply::Ok(text) | Reply::Error(text)) = &parsed.reply
                && let Some(x) = first_number(text)
            {
                prop_assert!(x.is_finite(), "{} from {:?}", x, line);
            }
        }
    }

    #[test]
    fn non_finite_numbers_are_no_position() {
        assert_eq!(first_number("nan 12"), Some(12.0));
        assert_eq!(first_number("inf"), None);
    }
}

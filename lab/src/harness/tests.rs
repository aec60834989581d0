use super::*;
use crate::link_model::Impairment;

fn short(arm: ArmBackend, seconds: f64) -> Scenario {
    Scenario {
        duration_s: seconds,
        arm,
        ..Scenario::default()
    }
}

#[test]
fn experiment_a_engages_and_tracks_on_a_perfect_link() {
    let r = run(&short(ArmBackend::Kinematic, 8.0)).unwrap();
    let m = &r.metrics;
    eprintln!("{m:#?}");
    assert!(m.engaged_s > 4.0, "engaged only {} s", m.engaged_s);
    assert!(m.max_error_m < 0.05, "max error {} m", m.max_error_m);
    assert!(
        m.commands_sent - m.commands_delivered <= 1,
        "only the last may be in flight"
    );
    assert!(!r.trace.is_empty());
}

#[test]
fn same_scenario_same_bits() {
    let s = Scenario {
        link: LinkScenario::symmetric(Impairment {
            loss: crate::link_model::LossModel::Random { probability: 0.05 },
            ..Impairment::delay(0.01, 0.002)
        }),
        ..short(ArmBackend::Kinematic, 3.0)
    };
    let a = run(&s).unwrap();
    let b = run(&s).unwrap();
    assert_eq!(a.trace.len(), b.trace.len());
    let bits = |r: &RunResult| {
        r.trace
            .iter()
            .flat_map(|t| {
                t.desired_m
                    .iter()
                    .chain(&t.slave_m)
                    .chain(&t.force_n)
                    .map(|v| v.to_bits())
                    .collect::<Vec<_>>()
            })
            .chain(r.stylus.iter().map(|s| s.speed_m_s.to_bits()))
            .collect::<Vec<u64>>()
    };
    assert_eq!(bits(&a), bits(&b), "two runs of one scenario differ");
    let other = run(&Scenario { seed: 2, ..s }).unwrap();
    assert_ne!(
        bits(&a),
        bits(&other),
        "the seed must matter on a lossy link"
    );
}

#[test]
fn delay_shows_in_the_master_rtt_estimate() {
    let s = Scenario {
        link: LinkScenario::symmetric(Impairment::delay(0.025, 0.0)),
        ..short(ArmBackend::Kinematic, 4.0)
    };
    let r = run(&s).unwrap();
    let rtt = r.metrics.final_rtt_estimate_s;
    assert!(
        (0.050..0.060).contains(&rtt),
        "RTT estimate {rtt} s on a 2 × 25 ms link"
    );
    assert!(r.metrics.engaged_s > 1.0);
}

#[test]
fn scenario_files_parse_and_bad_fields_are_named() {
    let s = Scenario::from_toml(
        r#"
        name = "wan"
        duration_s = 5.0
        script = "circle"
        mode = "joint-space"
        arm = "kinematic"
        [link.forward]
        delay_s = 0.05
        jitter_s = 0.005
        loss = { kind = "random", probability = 0.01 }
        "#,
    )
    .unwrap();
    assert_eq!(s.mode, ModeName::JointSpace);
    assert_eq!(s.link.forward.delay_s, 0.05);
    let err = Scenario::from_toml("duration_s = -1.0")
        .unwrap_err()
        .to_string();
    assert!(err.contains("duration_s"), "{err}");
    let err = Scenario::from_toml("speed = 3").unwrap_err().to_string();
    assert!(err.contains("speed"), "{err}");
}

#[test]
fn experiment_a_on_the_physics_arm() {
    let t0 = std::time::Instant::now();
    let r = run(&short(ArmBackend::Physics, 20.0)).unwrap();
    eprintln!("physics 20 s in {:?}: {:#?}", t0.elapsed(), r.metrics);
    assert!(r.metrics.engaged_s > 10.0);
}

#[test]
fn the_harness_states_are_the_programs_complete_states() {
    // Duplicates and reordering on the way in: the slave's own sequence filter drops them,
    // and the tick counts them in the states as the program does, with the session's tag.
    let s = Scenario {
        link: LinkScenario::symmetric(Impairment {
            reorder: true,
            duplicate_probability: 0.1,
            ..Impairment::delay(0.01, 0.004)
        }),
        ..short(ArmBackend::Kinematic, 3.0)
    };
    let r = run(&s).unwrap();
    let (_, last) = *r.states.last().unwrap();
    assert_ne!(last.session_tag, teleop_protocol::SessionTag::NONE);
    assert!(r
        .states
        .iter()
        .all(|(_, st)| st.session_tag == last.session_tag));
    assert!(last.counters.reordered > 0, "{:?}", last.counters);
    assert_eq!(
        u64::from(last.counters.reordered + last.counters.stale + last.counters.invalid),
        r.metrics.commands_dropped,
        "the states count every command the slave dropped"
    );
}

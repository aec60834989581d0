use super::*;

const MS: u64 = 1_000_000;

fn drain<T: Clone>(link: &mut VirtualLink<T>, until_ns: u64, step_ns: u64) -> Vec<(u64, T)> {
    let mut out = Vec::new();
    let mut t = 0;
    while t <= until_ns {
        while let Some(m) = link.recv(t) {
            out.push((t, m));
        }
        t += step_ns;
    }
    out
}

#[test]
fn fixed_delay_delivers_everything_after_the_delay() {
    let mut link = VirtualLink::new(Impairment::delay(0.010, 0.0), 1, 0).unwrap();
    for i in 0..100u64 {
        link.send(i * MS, i, 100);
    }
    let got = drain(&mut link, 200 * MS, MS);
    assert_eq!(got.len(), 100);
    for (t, i) in got {
        assert_eq!(t, i * MS + 10 * MS);
    }
}

#[test]
fn jitter_without_reorder_keeps_order_and_bounds() {
    let mut link = VirtualLink::new(Impairment::delay(0.010, 0.005), 7, 0).unwrap();
    for i in 0..1000u64 {
        link.send(i * MS, i, 100);
    }
    let got = drain(&mut link, 2000 * MS, MS / 10);
    assert_eq!(got.len(), 1000);
    assert!(got.windows(2).all(|w| w[0].1 < w[1].1), "FIFO order kept");
    for (t, i) in &got {
        let d = t - i * MS;
        assert!(
            (5 * MS - MS / 10..=15 * MS + MS / 10 + 5 * MS).contains(&d),
            "delay {d}"
        );
    }
}

#[test]
fn jitter_with_reorder_reorders_some() {
    let cfg = Impairment {
        reorder: true,
        ..Impairment::delay(0.010, 0.005)
    };
    let mut link = VirtualLink::new(cfg, 7, 0).unwrap();
    for i in 0..1000u64 {
        link.send(i * MS, i, 100);
    }
    let got = drain(&mut link, 2000 * MS, MS / 10);
    assert_eq!(got.len(), 1000);
    let inversions = got.windows(2).filter(|w| w[0].1 > w[1].1).count();
    assert!(inversions > 50, "only {inversions} inversions");
    for (t, i) in &got {
        let d = t - i * MS;
        assert!(
            (5 * MS - MS / 10..=15 * MS + MS / 10).contains(&d),
            "delay {d}"
        );
    }
}

#[test]
fn random_loss_matches_its_rate() {
    let cfg = Impairment {
        loss: LossModel::Random { probability: 0.1 },
        ..Impairment::default()
    };
    let mut link = VirtualLink::new(cfg, 42, 0).unwrap();
    for i in 0..20_000u64 {
        link.send(i, i, 10);
    }
    let lost = link.counters().lost as f64 / 20_000.0;
    assert!((lost - 0.1).abs() < 0.01, "lost {lost}");
}

#[test]
fn bursty_loss_has_its_mean_and_comes_in_bursts() {
    let model = LossModel::bursty(0.03, 5.0);
    assert!((model.mean_loss() - 0.03).abs() < 1e-12);
    let cfg = Impairment {
        loss: model,
        ..Impairment::default()
    };
    let mut imp = Impairer::new(cfg, 3, 0).unwrap();
    let fates: Vec<bool> = (0..100_000u64)
        .map(|i| imp.decide(i, 10) == Fate::Lost)
        .collect();
    let lost = fates.iter().filter(|l| **l).count() as f64 / fates.len() as f64;
    assert!((lost - 0.03).abs() < 0.006, "lost {lost}");
    let bursts = fates.windows(2).filter(|w| !w[0] && w[1]).count() as f64;
    let mean_burst = fates.iter().filter(|l| **l).count() as f64 / bursts;
    assert!(
        mean_burst > 3.0 && mean_burst < 7.0,
        "mean burst {mean_burst}"
    );
}

#[test]
fn blackout_loses_everything_inside_the_window_only() {
    let cfg = Impairment {
        blackouts: vec![Blackout {
            start_s: 1.0,
            duration_s: 2.0,
        }],
        ..Impairment::default()
    };
    let mut imp = Impairer::new(cfg, 1, 5 * MS).unwrap();
    let at = |s: f64| 5 * MS + (s * 1e9) as u64;
    assert!(matches!(imp.decide(at(0.99), 1), Fate::Deliver { .. }));
    assert_eq!(imp.decide(at(1.0), 1), Fate::Lost);
    assert_eq!(imp.decide(at(2.99), 1), Fate::Lost);
    assert!(matches!(imp.decide(at(3.0), 1), Fate::Deliver { .. }));
}

#[test]
fn bandwidth_cap_queues_packets() {
    let cfg = Impairment {
        bandwidth_bps: Some(8_000.0), // 1 byte per ms
        ..Impairment::default()
    };
    let mut imp = Impairer::new(cfg, 1, 0).unwrap();
    // Three 10-byte packets at once leave 10, 20 and 30 ms later.
    let times: Vec<_> = (0..3).map(|_| imp.decide(0, 10)).collect();
    assert_eq!(
        times,
        vec![
            Fate::Deliver {
                at_ns: 10 * MS,
                copies: 1
            },
            Fate::Deliver {
                at_ns: 20 * MS,
                copies: 1
            },
            Fate::Deliver {
                at_ns: 30 * MS,
                copies: 1
            },
        ]
    );
}

#[test]
fn duplication_delivers_two_copies() {
    let cfg = Impairment {
        duplicate_probability: 1.0,
        ..Impairment::default()
    };
    let mut link = VirtualLink::new(cfg, 1, 0).unwrap();
    link.send(0, 5u8, 1);
    assert_eq!(link.recv(0), Some(5));
    assert_eq!(link.recv(0), Some(5));
    assert_eq!(link.recv(0), None);
    assert_eq!(link.counters().duplicated, 1);
}

#[test]
fn same_seed_same_fates_other_seed_other_fates() {
    let cfg = Impairment {
        loss: LossModel::Random { probability: 0.3 },
        ..Impairment::delay(0.05, 0.02)
    };
    let run = |seed| {
        let mut imp = Impairer::new(cfg.clone(), seed, 0).unwrap();
        (0..1000u64)
            .map(|i| imp.decide(i * MS, 50))
            .collect::<Vec<_>>()
    };
    assert_eq!(run(9), run(9));
    assert_ne!(run(9), run(10));
}

#[test]
fn invalid_settings_are_named() {
    let cfg = Impairment {
        loss: LossModel::Random { probability: 1.5 },
        ..Impairment::default()
    };
    let err = cfg.validate().unwrap_err().to_string();
    assert!(err.contains("loss.probability"), "{err}");
    let cfg = Impairment {
        delay_s: f64::NAN,
        ..Impairment::default()
    };
    assert!(cfg.validate().unwrap_err().to_string().contains("delay_s"));
}

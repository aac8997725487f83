//! `mock:rest` hangs still for ever; a `stuck_at` channel reports its counts
//! whatever it feels, and nothing else changes.
#![allow(clippy::unwrap_used)]

use sim::{BoardModel, MockConfig, Scenario, Simulation};

#[test]
fn rest_stays_at_rest_and_a_stuck_channel_is_constant() {
    let board = BoardModel::from_toml_str("[channels.a5]\nstuck_at = 1234\n").unwrap();
    let config = MockConfig {
        board,
        ..MockConfig::new(Scenario::parse("rest").unwrap())
    };
    let mut sim = Simulation::new(&config).unwrap();
    let mut plain = Simulation::new(&MockConfig::new(Scenario::parse("rest").unwrap())).unwrap();
    let (mut lo, mut hi) = (i16::MAX, i16::MIN);
    for _ in 0..5000 {
        let (raw, truth) = sim.next_sample();
        let (other, _) = plain.next_sample();
        assert_eq!(
            (truth.theta1_rad, truth.theta2_rad, truth.omega1_radps),
            (0.0, 0.0, 0.0)
        );
        assert_eq!(raw.counts[4], 1234);
        for i in (0..8).filter(|&i| i != 4) {
            assert_eq!(raw.counts[i], other.counts[i], "channel a{}", i + 1);
        }
        lo = lo.min(raw.counts[2]);
        hi = hi.max(raw.counts[2]);
        assert_eq!(raw.flags, 0);
    }
    // A working radial channel reads −g (−4096 counts) with its noise.
    assert!(lo < hi && lo > -4110 && hi < -4080, "{lo}..{hi}");
    assert_eq!(sim.phases().len(), 1);
    let rail = BoardModel::from_toml_str("[channels.a1]\nstuck_at = 32767\n").unwrap();
    let mut sim = Simulation::new(&MockConfig {
        board: rail,
        ..MockConfig::new(Scenario::parse("rest").unwrap())
    })
    .unwrap();
    assert_eq!(sim.next_sample().0.flags & 1, 1);
}

//! A board file that sets none of the newer errors must give exactly the
//! samples the simulator gave before they existed.
//!
//! The fingerprints below were produced by the simulator as it was at commit
//! e6a1cad (before Coulomb friction, base excitation, the torque drive, the
//! board errors beyond gain, bias and noise density, and the model violations
//! were added), by running this very file against that commit (x86-64 Linux;
//! another libm may round `sin`/`cos` differently). They are not
//! physics: they pin the default path bit for bit, which is what "a new error
//! left at 0 changes nothing" means. It is a change detector, and the only
//! guard of that bit identity (the physics tests allow tolerances): it cannot
//! say whether samples are right, only that they moved. A change that means
//! to alter the default samples must say so and take new fingerprints (the
//! test prints them); the physics tests then carry the burden of correctness.

use sim::{BoardModel, MockConfig, Scenario, Simulation};

/// FNV-1a, 64 bit.
struct Fnv(u64);

impl Fnv {
    fn new() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }
    fn bytes(&mut self, b: &[u8]) {
        for &x in b {
            self.0 ^= u64::from(x);
            self.0 = self.0.wrapping_mul(0x0100_0000_01b3);
        }
    }
}

fn fingerprint(config: &MockConfig, n: usize) -> u64 {
    let mut sim = Simulation::new(config).expect("valid configuration");
    let mut h = Fnv::new();
    for _ in 0..n {
        let (raw, truth) = sim.next_sample();
        h.bytes(&raw.seq.to_le_bytes());
        h.bytes(&raw.board_time_us.to_le_bytes());
        for c in raw.counts {
            h.bytes(&c.to_le_bytes());
        }
        h.bytes(&raw.resolver.to_le_bytes());
        h.bytes(&raw.flags.to_le_bytes());
        for v in truth.values() {
            h.bytes(&v.to_bits().to_le_bytes());
        }
    }
    h.0
}

fn configs() -> Vec<(&'static str, MockConfig)> {
    let board = BoardModel::from_toml_str(
        "[channels.a1]\nbias = 0.05\ngain = 1.02\n[channels.a6]\nnoise_density = 1e-3\n[resolver]\nzero_offset = -0.4\n",
    )
    .expect("board file");
    vec![
        (
            "free-swing seed 7",
            MockConfig {
                seed: 7,
                ..MockConfig::new(Scenario::parse("free-swing").expect("scenario"))
            },
        ),
        (
            "forced seed 3 at 300 Hz",
            MockConfig {
                seed: 3,
                fs_hz: 300.0,
                ..MockConfig::new(Scenario::parse("forced").expect("scenario"))
            },
        ),
        (
            "free-swing with an old-style board file",
            MockConfig {
                seed: 11,
                board,
                ..MockConfig::default()
            },
        ),
    ]
}

/// Pre-change fingerprints, in the order of [`configs`].
///
/// Re-taken in issue 14 (branch perf2), a deliberate change of the default
/// samples: the fine step is now as coarse as accuracy allows (3 RK4 steps a
/// sample at 500 Hz instead of at least 10, so fewer analog-noise draws too)
/// and the dynamics take one `sin_cos` per angle (`Δ` from the difference
/// formulas). The fingerprints of e6a1cad had passed unchanged up to the
/// commit before; the new ones were printed by this test on that change.
/// Correctness of the new step: `sim::tests::
/// fewer_steps_stay_within_the_rk4_error_bound_of_a_fine_reference`.
const BEFORE: [u64; 3] = [
    0xdb66_dd74_f664_f55c,
    0xbd77_1e74_8c3f_1d37,
    0x5d7f_6d16_ff68_a599,
];

#[test]
fn default_path_is_bit_identical_to_before() {
    let got: Vec<u64> = configs()
        .iter()
        .map(|(_, c)| fingerprint(c, 5000))
        .collect();
    for ((name, _), got) in configs().iter().zip(&got) {
        println!("{name}: {got:#018x}");
    }
    for (((name, _), got), want) in configs().iter().zip(&got).zip(BEFORE) {
        assert_eq!(*got, want, "{name}: samples changed");
    }
}

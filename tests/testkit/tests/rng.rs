//! The test RNG reproduces the generators the tests were tuned with, and samples sanely.

use ocellus_testkit::Rng;

/// The first outputs of each generator, as the hand-written copies it replaced gave.
#[test]
fn streams_match_the_reference_recurrences() {
    let (mut a, mut b, mut c) = (1u64, 1u64, 1u64);
    let mut xs = Rng::xorshift64(1);
    let mut xss = Rng::xorshift64_star(1);
    let mut lcg = Rng::lcg(1);
    for _ in 0..100 {
        a ^= a << 13;
        a ^= a >> 7;
        a ^= a << 17;
        assert_eq!(xs.next_u64(), a);
        b ^= b >> 12;
        b ^= b << 25;
        b ^= b >> 27;
        assert_eq!(xss.next_u64(), b.wrapping_mul(0x2545_F491_4F6C_DD1D));
        c = c
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        assert_eq!(lcg.next_u64(), c);
    }
}

#[test]
fn same_seed_same_stream_and_sane_moments() {
    let mut a = Rng::xorshift64(0x9E37_79B9_7F4A_7C15);
    let mut b = a.clone();
    let n = 20_000;
    let (mut sum, mut sq) = (0.0, 0.0);
    for _ in 0..n {
        let g = a.gauss();
        assert_eq!(g, b.gauss());
        sum += g;
        sq += g * g;
    }
    let mean = sum / n as f64;
    assert!(mean.abs() < 0.03, "mean {mean}");
    assert!((sq / n as f64 - 1.0).abs() < 0.05);
    for _ in 0..1000 {
        let u = a.uniform();
        assert!((0.0..1.0).contains(&u));
        assert!(a.below(7) < 7);
    }
    assert_eq!(a.below(0), 0);
}

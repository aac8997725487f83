//! An hour at 500 Hz of eight channels through the whole analysis.
use characterise::{ChannelAnalyser, ChannelConfig};
use criterion::{criterion_group, criterion_main, Criterion};
fn bench(_c: &mut Criterion) {}
criterion_group!(benches, bench);
criterion_main!(benches);

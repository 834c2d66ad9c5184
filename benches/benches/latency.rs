//! Host latency of sfp-core's f32 and int8x16 policies at three sizes: one steady-state control
//! step and the warm-up (W evaluations). Ids are `<f32|int8x16>/<step|warmup>/<size>`.

#![allow(missing_docs)]

use std::hint::black_box;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, SamplingMode};
use sfp_benches::{blob, config, int8_blob, label, observation, GROUP, INT8_GROUP, SIZES, STEP, WARMUP};
use sfp_core::{GaussianNoise, Model, Policy};

fn latency(c: &mut Criterion) {
    for ((down_dims, kernel_size), group_name) in SIZES.iter().flat_map(|s| [(*s, GROUP), (*s, INT8_GROUP)]) {
        let cfg = config(down_dims, kernel_size);
        let size = label(&cfg);
        let blob = if group_name == GROUP { blob(&cfg) } else { int8_blob(&cfg) };
        let loaded = Model::from_blob(blob.as_bytes()).expect("blob loads");
        // As a host application runs it: repacked once for the host's kernels (bit-identical).
        let mut words = vec![0.0f32; loaded.packed_words()];
        let model = loaded.packed(&mut words).expect("the model packs");
        let mut arena = vec![0.0f32; model.arena_len()];
        let mut policy = Policy::new(&model, &mut arena).expect("arena is large enough");
        let mut noise = GaussianNoise::new(7);
        let obs = observation(cfg.obs_dim as usize);
        let mut action = vec![0.0f32; cfg.action_dim as usize];

        // One group per size, all named `f32`, so the ids read `f32/step/<size>`.
        let mut group = c.benchmark_group(group_name);
        group.sample_size(30).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(3));

        policy.step(&obs, &mut noise, &mut action).expect("warm-up runs");
        group.bench_function(BenchmarkId::new(STEP, &size), |b| {
            b.iter(|| policy.step(black_box(&obs), &mut noise, black_box(&mut action)).expect("step runs"))
        });
        // A warm-up is W evaluations (~0.5 s at the largest size here): flat sampling with
        // fewer samples keeps it inside the measurement time.
        group.sampling_mode(SamplingMode::Flat).sample_size(10);
        group.bench_function(BenchmarkId::new(WARMUP, &size), |b| {
            b.iter(|| {
                policy.reset();
                policy.step(black_box(&obs), &mut noise, black_box(&mut action)).expect("warm-up runs")
            })
        });
        group.finish();
    }
}

criterion_group!(benches, latency);
criterion_main!(benches);

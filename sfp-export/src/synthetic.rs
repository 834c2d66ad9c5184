//! Randomly initialised bundles for benchmarks and shape sweeps, where no trained checkpoint
//! of that size exists. Weights follow PyTorch's default fan-in scaling so activations stay in
//! a realistic range.

use std::collections::BTreeMap;

use sfp_core::source::TensorSource;
use sfp_core::tensor::{Element, Param, Shape, TensorPath};
use sfp_core::{Model, ModelConfig};

use crate::bundle::{Bundle, HostTensor};

/// SplitMix64: tiny, seedable, good enough for test weights.
struct SplitMix(u64);

impl SplitMix {
    fn uniform(&mut self) -> f32 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^= z >> 31;
        ((z >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
    }
}

/// Every tensor (name, shape) the architecture of `config` needs, in order.
pub fn tensor_shapes(config: &ModelConfig) -> Vec<(TensorPath, Shape)> {
    struct Collect(Vec<(TensorPath, Shape)>);
    impl<'a> TensorSource<'a> for Collect {
        fn take<T: Element>(&mut self, path: TensorPath, shape: Shape) -> Result<&'a [T], sfp_core::Error> {
            self.0.push((path, shape));
            Ok(&[])
        }
    }
    let mut collect = Collect(Vec::new());
    // Building over empty slices only records the shapes; the model itself is discarded.
    let _ = Model::check_tensors(config, sfp_core::blob::Precision::F32, sfp_core::SamplerKind::Shifted, &mut collect);
    collect.0
}

/// A bundle of `config` with random weights; the same seed gives the same bundle.
pub fn random_bundle(config: &ModelConfig, seed: u64) -> Bundle {
    let mut rng = SplitMix(seed);
    let mut tensors = BTreeMap::new();
    for (path, shape) in tensor_shapes(config) {
        let dims = shape.dims();
        let fan_in = match path {
            TensorPath::Upsample(_, Param::Weight) => dims[1] * dims[2],
            _ if dims.len() > 1 => dims[1..].iter().product(),
            _ => 1,
        } as f32;
        let bound = 1.0 / fan_in.sqrt();
        let values: Vec<f32> = match path {
            TensorPath::Normalizer(_) => (0..shape.numel()).map(|_| 0.5 + 0.5 * rng.uniform().abs()).collect(),
            TensorPath::Res { part: sfp_core::tensor::ResPart::Norm(_), param: Param::Weight, .. }
            | TensorPath::FinalBlockNorm(Param::Weight) => {
                (0..shape.numel()).map(|_| 1.0 + 0.1 * rng.uniform()).collect()
            }
            _ => (0..shape.numel()).map(|_| bound * rng.uniform()).collect(),
        };
        let shape = dims.iter().map(|&d| d as usize).collect();
        tensors.insert(path.to_string(), HostTensor { shape, values });
    }
    Bundle {
        config: *config,
        sampler: sfp_core::SamplerKind::Shifted,
        tensors,
        obs_limit: sfp_core::normalizer::DEFAULT_OBS_LIMIT,
    }
}

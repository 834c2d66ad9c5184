//! The reliability invariant (`docs/reliability.md`): for every blob `Model::from_blob`
//! accepts, every observation and noise row `Policy::step` accepts gives finite actions, and a
//! refused input leaves the policy as it was. One test per bad-input class of the issue, and
//! random corruption of blobs with their CRC recomputed.

use proptest::prelude::*;
use sfp_core::blob::{BlobHeader, Precision, TensorEntry, DATA_ALIGN, LEGACY_VERSION, PREFIX_LEN};
use sfp_core::normalizer::{DEFAULT_OBS_LIMIT, OBSERVATION_LIMIT};
use sfp_core::tensor::{NormParam, TensorPath};
use sfp_core::{Error, GaussianNoise, Model, NoiseSource, Policy, StreamNoise};
use sfp_export::quantize::{quantize_bundle, Calibration};
use sfp_export::{AlignedBytes, Bundle, ExportError};
use sfp_tests::fixtures_dir;

fn small_bundle() -> Bundle {
    Bundle::load(&fixtures_dir().join("small_w8_k5")).unwrap()
}

fn small_blob() -> Vec<u8> {
    sfp_export::convert_f32(&small_bundle()).unwrap()
}

fn small_int8_blob() -> Vec<u8> {
    let bundle = small_bundle();
    let blob_bytes = bundle.f32_blob().unwrap();
    let model = blob_bytes.model().unwrap();
    let calib = Calibration::from_sampler(&model, 2, 8, 1).unwrap();
    quantize_bundle(&bundle, &calib, Precision::Int8x16).unwrap()
}

fn load(bytes: &[u8]) -> Result<(), Error> {
    Model::from_blob(AlignedBytes::new(bytes).as_bytes()).map(|_| ())
}

/// Rewrites a blob's header and tensor table (and its lengths and CRC), keeping its data.
fn rewrite(blob: &[u8], edit: impl FnOnce(&mut BlobHeader, &mut Vec<TensorEntry>)) -> Vec<u8> {
    let header_len = u32::from_le_bytes(blob[12..16].try_into().unwrap()) as usize;
    let (mut header, mut rest) = postcard::take_from_bytes::<BlobHeader>(&blob[PREFIX_LEN..]).unwrap();
    let mut entries = Vec::new();
    for _ in 0..header.tensor_count {
        let (e, r) = postcard::take_from_bytes::<TensorEntry>(rest).unwrap();
        entries.push(e);
        rest = r;
    }
    let data = &blob[(PREFIX_LEN + header_len).next_multiple_of(DATA_ALIGN)..blob.len() - 4];
    edit(&mut header, &mut entries);
    let mut table = postcard::to_allocvec(&header).unwrap();
    for e in &entries {
        table.extend(postcard::to_allocvec(e).unwrap());
    }
    seal(&table, data)
}

/// A blob with `table` as its header region and `data` as its data section.
fn seal(table: &[u8], data: &[u8]) -> Vec<u8> {
    let data_start = (PREFIX_LEN + table.len()).next_multiple_of(DATA_ALIGN);
    let total = data_start + data.len() + 4;
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(b"SFPB");
    out.extend_from_slice(&sfp_core::blob::STATE_VERSION.to_le_bytes());
    out.extend_from_slice(&0u16.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&(table.len() as u32).to_le_bytes());
    out.extend_from_slice(table);
    out.resize(data_start, 0);
    out.extend_from_slice(data);
    reseal_append(out)
}

fn reseal_append(mut out: Vec<u8>) -> Vec<u8> {
    let crc = sfp_core::blob::CRC.checksum(&out);
    out.extend_from_slice(&crc.to_le_bytes());
    out
}

/// Recomputes the CRC of a whole blob in place.
fn reseal(blob: &mut [u8]) {
    let n = blob.len();
    let crc = sfp_core::blob::CRC.checksum(&blob[..n - 4]);
    blob[n - 4..].copy_from_slice(&crc.to_le_bytes());
}

/// The data-section byte offset of tensor `index`'s first value.
fn tensor_bytes(blob: &[u8], index: usize) -> usize {
    let header_len = u32::from_le_bytes(blob[12..16].try_into().unwrap()) as usize;
    let (header, mut rest) = postcard::take_from_bytes::<BlobHeader>(&blob[PREFIX_LEN..]).unwrap();
    assert!(index < header.tensor_count as usize);
    let mut entry = None;
    for _ in 0..=index {
        let (e, r) = postcard::take_from_bytes::<TensorEntry>(rest).unwrap();
        entry = Some(e);
        rest = r;
    }
    (PREFIX_LEN + header_len).next_multiple_of(DATA_ALIGN) + entry.unwrap().offset as usize
}

/// Runs `steps` steps of a policy over `blob` on observations around the normaliser's
/// centre, returning the actions.
fn actions(blob: &[u8], observations: &[Vec<f32>], seed: u64) -> Vec<Result<Vec<f32>, Error>> {
    let bytes = AlignedBytes::new(blob);
    let model = Model::from_blob(bytes.as_bytes()).unwrap();
    let mut arena = vec![0.0; model.arena_len()];
    let mut policy = Policy::new(&model, &mut arena).unwrap();
    let mut noise = GaussianNoise::new(seed);
    let mut action = vec![0.0; model.config().action_dim as usize];
    observations.iter().map(|o| policy.step(o, &mut noise, &mut action).map(|()| action.clone())).collect()
}

fn obs(value: f32) -> Vec<f32> {
    vec![value; small_bundle().config.obs_dim as usize]
}

// --- Class 1: a finite but huge observation -------------------------------------------------

#[test]
fn a_huge_finite_observation_is_refused_and_leaves_the_episode_as_it_was() {
    let blob = small_blob();
    for huge in [f32::MAX, -1e30, 1e8] {
        let with_glitch = actions(&blob, &[obs(0.1), obs(huge), obs(0.2), obs(0.3)], 5);
        assert!(matches!(with_glitch[1], Err(Error::ObservationOutOfRange { index: 0, .. })), "{:?}", with_glitch[1]);
        let without = actions(&blob, &[obs(0.1), obs(0.2), obs(0.3)], 5);
        // The refused step drew no noise and changed nothing: the episode goes on bit for bit.
        let ok: Vec<_> = with_glitch.into_iter().filter_map(Result::ok).collect();
        let expected: Vec<_> = without.into_iter().map(Result::unwrap).collect();
        assert_eq!(ok, expected, "huge {huge}");
    }
    // The first observation (the warm-up) is refused too, and the next one warms up.
    let first = actions(&blob, &[obs(f32::MAX), obs(0.1)], 5);
    assert!(first[0].is_err());
    assert_eq!(first[1].as_ref().unwrap(), actions(&blob, &[obs(0.1)], 5)[0].as_ref().unwrap());
}

#[test]
fn observations_up_to_the_limit_pass_unchanged() {
    // Normalised values beyond the training range but inside the limit are used as they are.
    let bundle = small_bundle();
    let blob_bytes = bundle.f32_blob().unwrap();
    let model = blob_bytes.model().unwrap();
    let n = model.normalizer();
    let o = bundle.config.obs_dim as usize;
    assert_eq!(n.obs_limit(), DEFAULT_OBS_LIMIT, "a bundle without obs_limit gets the default");
    let mut raw = vec![0.0; o];
    n.unnormalize_obs(&vec![0.99 * DEFAULT_OBS_LIMIT; o], &mut raw);
    let out = actions(&small_blob(), &[raw.clone(), raw], 3);
    assert!(out.iter().all(|a| a.as_ref().is_ok_and(|a| a.iter().all(|v| v.is_finite()))), "{out:?}");
}

/// The metres-for-millimetres mistake: an observation a few training ranges outside what the
/// policy saw is refused by the blob's limit (before, anything within ±1e4 normalised acted),
/// naming the value and the limit; the limit comes from `config.json`'s `obs_limit`.
#[test]
fn an_observation_far_outside_the_training_range_is_refused_by_the_blobs_limit() {
    let mut bundle = small_bundle();
    let o = bundle.config.obs_dim as usize;
    let unnormalize = |bundle: &Bundle, v: f32| {
        let blob = bundle.f32_blob().unwrap();
        let model = blob.model().unwrap();
        let mut raw = vec![0.0; o];
        model.normalizer().unnormalize_obs(&vec![v; o], &mut raw);
        raw
    };
    for limit in [DEFAULT_OBS_LIMIT, 1.5, 50.0] {
        bundle.obs_limit = limit;
        let blob = sfp_export::convert_f32(&bundle).unwrap();
        let inside = unnormalize(&bundle, 0.98 * limit);
        let outside = unnormalize(&bundle, 1.02 * limit);
        let out = actions(&blob, &[inside.clone(), outside, inside], 3);
        assert!(out[0].is_ok() && out[2].is_ok(), "{out:?}");
        match out[1] {
            Err(Error::ObservationOutOfRange { index: 0, value, limit: l }) => {
                assert_eq!(l, limit);
                assert!((value - 1.02 * limit).abs() < 1e-3 * limit, "{value}");
            }
            ref other => panic!("limit {limit}: {other:?}"),
        }
        // Quantised blobs carry the same limit.
        let bytes = AlignedBytes::new(&sfp_export::convert_f32(&bundle).unwrap());
        let model = Model::from_blob(bytes.as_bytes()).unwrap();
        let calib = Calibration::from_sampler(&model, 1, 4, 1).unwrap();
        let q = AlignedBytes::new(&quantize_bundle(&bundle, &calib, Precision::Int8x16).unwrap());
        assert_eq!(Model::from_blob(q.as_bytes()).unwrap().normalizer().obs_limit(), limit);
    }
}

/// A blob stating an unusable limit is refused at load; one of format version 1 (no limit in
/// its header) loads with the legacy ±1e4, as it always ran.
#[test]
fn blob_observation_limits_are_checked_and_version_1_keeps_its_legacy_limit() {
    let blob = small_blob();
    for bad in [0.5f32, 0.0, -4.0, f32::NAN, f32::INFINITY, 2.0 * OBSERVATION_LIMIT] {
        let edited = rewrite(&blob, |h, _| h.obs_limit = bad);
        assert!(matches!(load(&edited), Err(Error::ObservationLimit { .. })), "{bad}: {:?}", load(&edited));
    }
    // The same blob written as version 1: its header without the trailing f32.
    let header_len = u32::from_le_bytes(blob[12..16].try_into().unwrap()) as usize;
    let (header, entries) =
        postcard::take_from_bytes::<BlobHeader>(&blob[PREFIX_LEN..PREFIX_LEN + header_len]).unwrap();
    let mut table = postcard::to_allocvec(&header).unwrap();
    table.truncate(table.len() - 4);
    table.extend_from_slice(entries);
    let data = &blob[(PREFIX_LEN + header_len).next_multiple_of(DATA_ALIGN)..blob.len() - 4];
    let mut v1 = seal(&table, data);
    v1[4..6].copy_from_slice(&LEGACY_VERSION.to_le_bytes());
    reseal(&mut v1);
    let bytes = AlignedBytes::new(&v1);
    let model = Model::from_blob(bytes.as_bytes()).unwrap();
    assert_eq!(model.normalizer().obs_limit(), OBSERVATION_LIMIT);
    assert_eq!(sfp_core::blob::Blob::parse(bytes.as_bytes()).unwrap().version(), LEGACY_VERSION);
    // A version-2 reader of the version-1 header would find it a byte string short.
    let mut as_v2 = v1.clone();
    as_v2[4..6].copy_from_slice(&sfp_core::blob::STATE_VERSION.to_le_bytes());
    reseal(&mut as_v2);
    assert!(load(&as_v2).is_err());
    assert_eq!(load(&blob), Ok(()));
}

// --- Class 2: non-finite or degenerate stored values ----------------------------------------

#[test]
fn a_bundle_with_a_non_finite_value_is_refused_naming_the_tensor() {
    for (name, value) in
        [("model.final_conv.1.bias", f32::NAN), ("model.mid_modules.0.blocks.0.block.0.weight", f32::INFINITY)]
    {
        let mut bundle = small_bundle();
        bundle.tensors.get_mut(name).unwrap().values[1] = value;
        let err = sfp_export::convert_f32(&bundle).unwrap_err();
        assert!(err.to_string().contains(name), "{err}");
        assert!(matches!(err, ExportError::Core(Error::NonFiniteTensor { index: 1, .. })), "{err}");
    }
}

#[test]
fn a_zero_action_scale_is_refused() {
    let mut bundle = small_bundle();
    bundle.tensors.get_mut("normalizer.params_dict.action.scale").unwrap().values[2] = 0.0;
    let err = sfp_export::convert_f32(&bundle).unwrap_err();
    let path = TensorPath::Normalizer(NormParam::ActionScale);
    assert!(matches!(err, ExportError::Core(Error::DegenerateTensor { path: p, index: 2 }) if p == path), "{err}");
}

#[test]
fn a_blob_with_a_non_finite_stored_value_is_refused_in_every_format() {
    for blob in [small_blob(), small_int8_blob()] {
        // Tensor 4 is the time encoder's / the quantised io scales; poison the last tensor's
        // first value too (the output conv's bias or dequant).
        let bytes = AlignedBytes::new(&blob);
        let model = Model::from_blob(bytes.as_bytes()).unwrap();
        let count = sfp_core::blob::Blob::parse(bytes.as_bytes()).unwrap().header().tensor_count as usize;
        drop(model);
        for index in [0, 4, count - 1] {
            let mut bad = blob.clone();
            let at = tensor_bytes(&bad, index);
            let is_f32 = {
                let (_, mut rest) = postcard::take_from_bytes::<BlobHeader>(&bad[PREFIX_LEN..]).unwrap();
                let mut e = None;
                for _ in 0..=index {
                    let (x, r) = postcard::take_from_bytes::<TensorEntry>(rest).unwrap();
                    e = Some(x);
                    rest = r;
                }
                e.unwrap().dtype == 0
            };
            if !is_f32 {
                continue;
            }
            bad[at..at + 4].copy_from_slice(&f32::NAN.to_le_bytes());
            reseal(&mut bad);
            assert!(
                matches!(load(&bad), Err(Error::NonFiniteTensor { index: 0, .. })),
                "tensor {index}: {:?}",
                load(&bad)
            );
        }
    }
}

// --- Class 3: overlapping or aliasing tensor-table entries ----------------------------------

#[test]
fn aliased_or_overlapping_entries_are_refused() {
    let blob = small_blob();
    // The action scale (entry 2) aliased onto the observation scale's bytes (entry 0).
    let aliased = rewrite(&blob, |_, e| e[2].offset = e[0].offset);
    assert_eq!(load(&aliased), Err(Error::TensorLayout { index: 2 }));
    // An entry pointed past the data section, and one misaligned.
    let beyond = rewrite(&blob, |_, e| e[5].offset = u32::MAX - 15);
    assert_eq!(load(&beyond), Err(Error::TensorLayout { index: 5 }));
    let misaligned = rewrite(&blob, |_, e| e[3].offset += 4);
    assert_eq!(load(&misaligned), Err(Error::TensorLayout { index: 3 }));
    // Untouched, the rewrite reproduces the blob exactly (so the cases above test one change).
    assert_eq!(rewrite(&blob, |_, _| {}), blob);
}

// --- Class 4: lax format fields -------------------------------------------------------------

#[test]
fn a_non_zero_reserved_field_is_refused() {
    let mut blob = small_blob();
    blob[6] = 1;
    reseal(&mut blob);
    assert_eq!(load(&blob), Err(Error::ReservedField { found: 1 }));
}

#[test]
fn a_header_length_beyond_the_header_is_refused() {
    let blob = small_blob();
    let header_len = u32::from_le_bytes(blob[12..16].try_into().unwrap()) as usize;
    let data = &blob[(PREFIX_LEN + header_len).next_multiple_of(DATA_ALIGN)..blob.len() - 4];
    // The same header and table followed by 16 stray bytes the header length claims.
    let mut table = blob[PREFIX_LEN..PREFIX_LEN + header_len].to_vec();
    table.extend_from_slice(&[0u8; 16]);
    let padded = seal(&table, data);
    assert_eq!(load(&padded), Err(Error::HeaderLength { stated: header_len as u32 + 16, decoded: header_len as u32 }));
}

/// Table entries are read field by field as the writer lays them out: a rank outside 1..=3
/// and dimensions beyond the rank other than 1 are refused, even with a valid CRC (they were
/// read as rank 3 and ignored).
#[test]
fn table_entries_with_a_bad_rank_or_stray_dims_are_refused() {
    let blob = small_blob();
    for rank in [0u8, 4, 255] {
        let bad = rewrite(&blob, |_, e| e[1].rank = rank);
        assert_eq!(load(&bad), Err(Error::TensorRank { index: 1, rank }));
    }
    // Entry 0, the observation scale, is rank 1: its second and third dims must be 1.
    for dim in [1usize, 2] {
        let bad = rewrite(&blob, |_, e| {
            assert_eq!(e[0].rank, 1);
            e[0].dims[dim] = 7;
        });
        assert_eq!(load(&bad), Err(Error::UnusedDims { index: 0 }));
    }
    // A rank-3 convolution weight stated as rank 2 with its third dim kept.
    let conv = rewrite(&blob, |_, e| {
        let i = e.iter().position(|t| t.rank == 3 && t.dims[2] > 1).unwrap();
        e[i].rank = 2;
    });
    assert!(matches!(load(&conv), Err(Error::UnusedDims { .. })), "{:?}", load(&conv));
}

/// Every byte no tensor owns is zero, and the data section ends at the 16-byte boundary after
/// the last tensor; a blob with a stray byte in any padding, or extra bytes at the end, is
/// refused naming the offset (before, it loaded and acted).
#[test]
fn non_zero_padding_and_trailing_data_are_refused() {
    let mut paddings_seen = [false; 3];
    for blob in [small_blob(), small_int8_blob()] {
        let header_len = u32::from_le_bytes(blob[12..16].try_into().unwrap()) as usize;
        let (header, mut rest) = postcard::take_from_bytes::<BlobHeader>(&blob[PREFIX_LEN..]).unwrap();
        let data_start = (PREFIX_LEN + header_len).next_multiple_of(DATA_ALIGN);
        let mut gaps = vec![(PREFIX_LEN + header_len, data_start, 0)];
        let mut end = 0usize;
        for _ in 0..header.tensor_count {
            let (e, r) = postcard::take_from_bytes::<TensorEntry>(rest).unwrap();
            rest = r;
            gaps.push((data_start + end, data_start + e.offset as usize, 1));
            end = (e.offset + e.byte_len) as usize;
        }
        gaps.push((data_start + end, blob.len() - 4, 2));
        for (from, to, kind) in gaps {
            if from == to {
                continue;
            }
            paddings_seen[kind] = true;
            for at in [from, to - 1] {
                let mut bad = blob.clone();
                bad[at] = 0x5a;
                reseal(&mut bad);
                assert_eq!(load(&bad), Err(Error::NonZeroPadding { offset: at as u32 }), "padding kind {kind}");
            }
        }
        // Sixteen more zero bytes after the data.
        let data = &blob[data_start..blob.len() - 4];
        let mut longer = data.to_vec();
        longer.extend_from_slice(&[0u8; DATA_ALIGN]);
        let table = &blob[PREFIX_LEN..PREFIX_LEN + header_len];
        assert_eq!(load(&seal(table, data)), Ok(()), "the seal reproduces a loadable blob");
        assert_eq!(
            load(&seal(table, &longer)),
            Err(Error::DataLength { found: (data.len() + DATA_ALIGN) as u32, expected: data.len() as u32 })
        );
    }
    assert_eq!(paddings_seen, [true; 3], "each kind of padding was exercised");
}

#[test]
fn sampler_fields_that_do_not_apply_are_refused() {
    let blob = small_blob();
    let with_execute = rewrite(&blob, |h, _| h.execute = 4);
    assert_eq!(load(&with_execute), Err(Error::UnusedSamplerField { field: "execute" }));
    let with_steps = rewrite(&blob, |h, _| h.euler_steps = 10);
    assert_eq!(load(&with_steps), Err(Error::UnusedSamplerField { field: "euler_steps" }));
}

/// A streaming header whose stored chunks disagree with `W / execute`, or whose chunks do not
/// divide the 100 DDPM steps, is refused (the small fixture has W = 8).
#[test]
fn streaming_sampler_fields_that_do_not_fit_the_window_are_refused() {
    let blob = small_blob();
    let streaming = |execute, chunks| {
        rewrite(&blob, |h, _| {
            (h.sampler, h.execute, h.euler_steps) = (3, execute, chunks);
        })
    };
    let refused = Err(Error::Config(sfp_core::ConfigError::StreamingChunks { window: 8, execute: 4 }));
    assert_eq!(load(&streaming(4, 3)), refused, "chunks not W / execute");
    let refused = Err(Error::Config(sfp_core::ConfigError::StreamingChunks { window: 8, execute: 1 }));
    assert_eq!(load(&streaming(1, 8)), refused, "8 chunks do not divide 100");
    let unknown = rewrite(&blob, |h, _| h.sampler = 4);
    assert_eq!(load(&unknown), Err(Error::UnsupportedSampler { code: 4 }));
}

// --- Class 5: noise seeds -------------------------------------------------------------------

#[test]
fn distinct_64_bit_seeds_give_distinct_episodes() {
    let blob = small_blob();
    let run = |seed| actions(&blob, &[obs(0.1), obs(0.2)], seed).into_iter().map(Result::unwrap).collect::<Vec<_>>();
    assert_ne!(run(1 << 32), run(1 << 16));
    assert_ne!(run(u64::MAX), run(0));
}

// --- Class 6: injected noise ----------------------------------------------------------------

#[test]
fn non_finite_or_huge_injected_noise_is_refused_and_changes_nothing() {
    let bytes = AlignedBytes::new(&small_blob());
    let model = Model::from_blob(bytes.as_bytes()).unwrap();
    let cfg = *model.config();
    let (wd, d) = (cfg.window_len(), cfg.action_dim as usize);
    let mut arena = vec![0.0; model.arena_len()];
    let mut action = vec![0.0; d];
    for bad in [f32::NAN, f32::INFINITY, 1e6] {
        // A bad value in the warm-up window.
        let mut warm = vec![0.5f32; wd];
        warm[3] = bad;
        let mut policy = Policy::new(&model, &mut arena).unwrap();
        let err = policy.step(&obs(0.1), &mut StreamNoise::new(&warm), &mut action).unwrap_err();
        assert_eq!(err, Error::NoiseOutOfRange { index: 3 });
        assert_eq!(policy.steps_taken(), 0);
        // A bad row at a steady step: refused without consuming it (a retry meets it again),
        // and the policy continued with good rows goes on exactly as if it never came.
        let good: Vec<f32> = (0..wd + 2 * d).map(|i| ((i * 7919) % 17) as f32 / 17.0 - 0.5).collect();
        let mut with_bad = good[..wd + d].to_vec();
        with_bad.extend(std::iter::repeat_n(bad, d));
        with_bad.extend_from_slice(&good[wd + d..]);
        let mut policy = Policy::new(&model, &mut arena).unwrap();
        let mut noise = StreamNoise::new(&with_bad);
        policy.step(&obs(0.1), &mut noise, &mut action).unwrap();
        policy.step(&obs(0.2), &mut noise, &mut action).unwrap();
        let remaining = noise.remaining();
        for _ in 0..2 {
            assert_eq!(policy.step(&obs(0.3), &mut noise, &mut action), Err(Error::NoiseOutOfRange { index: 0 }));
            assert_eq!((noise.remaining(), policy.steps_taken()), (remaining, 2), "nothing consumed or taken");
        }
        policy.step(&obs(0.3), &mut StreamNoise::new(&good[wd + d..]), &mut action).unwrap();
        let after_bad = action.clone();
        let mut policy = Policy::new(&model, &mut arena).unwrap();
        let mut noise = StreamNoise::new(&good);
        for o in [0.1, 0.2, 0.3] {
            policy.step(&obs(o), &mut noise, &mut action).unwrap();
        }
        assert_eq!(after_bad, action, "bad {bad}");
    }
}

// --- The last line of defence ---------------------------------------------------------------

#[test]
fn a_network_that_overflows_is_refused_and_warms_up_again() {
    // Finite but huge output weights: every value is finite, the velocity is not.
    let mut bundle = small_bundle();
    for v in &mut bundle.tensors.get_mut("model.final_conv.1.weight").unwrap().values {
        *v = 3e38;
    }
    // The exporter refuses it (below); written without that check, the runtime's last line of
    // defence still holds.
    let arena = Model::arena_words(&bundle.config, Precision::F32).unwrap() as u32;
    let tensors = bundle.tensors_in_order().unwrap();
    let blob =
        sfp_export::writer::write_f32_blob(&bundle.config, bundle.sampler, bundle.obs_limit, arena, &tensors).unwrap();
    let bytes = AlignedBytes::new(&blob);
    let model = Model::from_blob(bytes.as_bytes()).unwrap();
    let mut arena = vec![0.0; model.arena_len()];
    let mut policy = Policy::new(&model, &mut arena).unwrap();
    let mut action = vec![0.0; model.config().action_dim as usize];
    let err = policy.step(&obs(0.1), &mut GaussianNoise::new(1), &mut action).unwrap_err();
    assert_eq!(err, Error::NonFiniteOutput);
    assert_eq!(policy.steps_taken(), 0);
    assert_eq!(policy.evaluations_next_step(), model.config().window, "the next step warms up again");
}

/// A finite checkpoint whose network overflows f32 is refused at convert time (it converted,
/// then failed every step on the device). Checkpoints with one huge weight either are refused
/// too or, where they convert, act finitely on random in-range observations.
#[test]
fn the_exporter_refuses_a_policy_that_cannot_act() {
    let huge = |name: &str, all: bool, value: f32| {
        let mut bundle = small_bundle();
        let values = &mut bundle.tensors.get_mut(name).unwrap().values;
        let n = if all { values.len() } else { 1 };
        values[..n].fill(value);
        bundle
    };
    let all = huge("model.final_conv.1.weight", true, 3e38);
    // The int8 conversion starts from the same f32 blob (its calibration runs on it).
    for result in [sfp_export::convert_f32(&all).map(|_| ()), all.f32_blob().map(|_| ())] {
        assert!(matches!(result, Err(ExportError::CannotAct { .. })), "{result:?}");
    }
    let mut refused = 0;
    for name in [
        "model.final_conv.1.weight",
        "model.down_modules.0.0.blocks.0.block.0.weight",
        "normalizer.params_dict.action.scale",
    ] {
        let value = if name.contains("scale") { 1e-38 } else { 1e38 };
        let bundle = huge(name, false, value);
        match sfp_export::convert_f32(&bundle) {
            Err(ExportError::CannotAct { .. }) => refused += 1,
            Err(e) => panic!("{name}: {e}"),
            Ok(blob) => {
                let bytes = AlignedBytes::new(&blob);
                let model = Model::from_blob(bytes.as_bytes()).unwrap();
                let mut rng = GaussianNoise::new(3);
                let o = model.config().obs_dim as usize;
                let observations: Vec<Vec<f32>> = (0..200)
                    .map(|_| {
                        let normalised: Vec<f32> = (0..o).map(|_| rng.next_gaussian().clamp(-3.0, 3.0)).collect();
                        let mut raw = vec![0.0; o];
                        model.normalizer().unnormalize_obs(&normalised, &mut raw);
                        raw
                    })
                    .collect();
                for (k, a) in actions(&blob, &observations, 4).iter().enumerate() {
                    assert!(a.is_ok(), "{name}: step {k}: {a:?}");
                }
            }
        }
    }
    assert!(refused > 0, "at least one single-weight checkpoint overflows");
}

// --- Random corruption with the CRC recomputed ----------------------------------------------

/// Every corruption of a valid blob, resealed so it passes the checksum, is either refused
/// with a typed error or runs several steps with finite actions (or refuses a step with one).
fn corrupted_blob_is_an_error_or_finite(blob: &[u8], flips: &[(usize, u8)]) {
    let mut bad = blob.to_vec();
    for &(at, mask) in flips {
        let at = at % (bad.len() - 4);
        bad[at] ^= mask.max(1);
    }
    reseal(&mut bad);
    let bytes = AlignedBytes::new(&bad);
    let Ok(model) = Model::from_blob(bytes.as_bytes()) else { return };
    if model.arena_len() > 1 << 20 {
        return;
    }
    let mut arena = vec![0.0; model.arena_len()];
    let mut policy = Policy::new(&model, &mut arena).unwrap();
    let cfg = *model.config();
    let mut action = vec![0.0; cfg.action_dim as usize];
    let mut noise = GaussianNoise::new(3);
    for k in 0..3 {
        let o = vec![0.1 * k as f32; cfg.obs_dim as usize];
        if policy.step(&o, &mut noise, &mut action).is_ok() {
            assert!(action.iter().all(|v| v.is_finite()), "step {k}: {action:?}");
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    #[test]
    fn corrupted_f32_blobs_give_errors_or_finite_actions(flips in prop::collection::vec((any::<usize>(), any::<u8>()), 1..6)) {
        corrupted_blob_is_an_error_or_finite(&SMALL_F32.with(|b| b.clone()), &flips);
    }

    #[test]
    fn corrupted_int8_blobs_give_errors_or_finite_actions(flips in prop::collection::vec((any::<usize>(), any::<u8>()), 1..6)) {
        corrupted_blob_is_an_error_or_finite(&SMALL_INT8.with(|b| b.clone()), &flips);
    }

    #[test]
    fn corrupted_headers_give_errors_or_finite_actions(flips in prop::collection::vec((0usize..160, any::<u8>()), 1..4)) {
        // Concentrated on the prefix, the postcard header and the tensor table.
        corrupted_blob_is_an_error_or_finite(&SMALL_F32.with(|b| b.clone()), &flips);
    }
}

thread_local! {
    static SMALL_F32: Vec<u8> = small_blob();
    static SMALL_INT8: Vec<u8> = small_int8_blob();
}

#[test]
fn noise_sources_fill_nothing_on_error() {
    // The contract the policy relies on to stay unchanged when noise runs out.
    let mut short = StreamNoise::new(&[1.0, 2.0]);
    let mut out = [9.0; 3];
    assert_eq!(short.fill(&mut out), Err(Error::NoiseExhausted));
    assert_eq!(out, [9.0; 3]);
}

// --- Tools: golden files with non-finite inputs ---------------------------------------------

/// `sfp-export eval` refuses a golden file whose inputs hold NaN or infinity, naming the
/// tensor and the index (it ran them and wrote NaN rows, or finite garbage through an int8
/// blob's quantiser, with exit 0).
#[test]
fn golden_files_with_non_finite_inputs_are_refused() {
    let dir = fixtures_dir().join("default");
    let bytes = std::fs::read(dir.join("io.safetensors")).unwrap();
    let config = sfp_export::Bundle::load(&dir).unwrap().config;
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let tensors: Vec<(String, Vec<usize>, Vec<f32>)> = st
        .tensors()
        .into_iter()
        .map(|(name, view)| {
            let values = view.data().chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().unwrap())).collect();
            (name, view.shape().to_vec(), values)
        })
        .collect();
    let write = |poison: Option<(&str, f32)>| {
        let owned: Vec<(String, Vec<usize>, Vec<f32>)> = tensors
            .iter()
            .map(|(n, s, v)| {
                let mut v = v.clone();
                if let Some((_, value)) = poison.filter(|(name, _)| name == n) {
                    v[5] = value;
                }
                (n.clone(), s.clone(), v)
            })
            .collect();
        let views: Vec<(&str, Vec<usize>, &[f32])> =
            owned.iter().map(|(n, s, v)| (n.as_str(), s.clone(), v.as_slice())).collect();
        sfp_export::serialize_f32(&views).unwrap()
    };
    assert!(sfp_export::GoldenFile::parse(&write(None), &config).is_ok());
    for name in ["net.sample", "net.timestep", "net.global_cond", "roll.obs", "roll.noise"] {
        for value in [f32::NAN, f32::INFINITY] {
            let err = sfp_export::GoldenFile::parse(&write(Some((name, value))), &config).unwrap_err();
            assert!(err.to_string().contains(&format!("{name} value 5 is")), "{name}: {err}");
        }
    }
}

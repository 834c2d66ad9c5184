//! Quantised blobs against the PyTorch f32 reference: accuracy and size on every fixture.

use sfp_core::blob::Precision;
use sfp_export::golden::{eval_network, eval_rollout, unscheduled_items};
use sfp_export::quantize::{quantize_bundle, Calibration};
use sfp_export::{AlignedBytes, Bundle};
use sfp_tests::{fixture_dirs, Fixture};

/// sqrt(mean((a-b)²)) / sqrt(mean(b²)) over the rows that are not NaN.
fn relative_rmse(ours: &[f32], reference: &[f32]) -> f32 {
    let (mut err, mut norm) = (0.0f64, 0.0f64);
    for (a, b) in ours.iter().zip(reference) {
        if a.is_nan() {
            continue;
        }
        err += ((a - b) as f64).powi(2);
        norm += (*b as f64).powi(2);
    }
    (err / norm).sqrt() as f32
}

struct Measured {
    net_rmse: f32,
    scheduled: usize,
    batch: usize,
    rollout_err: f32,
    blob_bytes: usize,
}

fn measure(f: &Fixture, bundle: &Bundle, calib: &Calibration, precision: Precision) -> Measured {
    let blob = AlignedBytes::new(&quantize_bundle(bundle, calib, precision).unwrap());
    let model = sfp_core::Model::from_blob(blob.as_bytes()).unwrap();
    let net = f.golden.net.as_ref().unwrap();
    let ours = eval_network(&model, net).unwrap();
    let d = model.config().action_dim as usize;
    let actions = eval_rollout(&model, f.golden.roll.as_ref().unwrap()).unwrap();
    let rollout_err = actions
        .iter()
        .zip(f.golden.roll_action.as_ref().unwrap())
        .enumerate()
        .map(|(i, (a, r))| (a - r).abs() / model.normalizer().action_range(i % d))
        .fold(0.0f32, f32::max);
    Measured {
        net_rmse: relative_rmse(&ours, f.golden.net_velocity.as_ref().unwrap()),
        scheduled: net.batch - unscheduled_items(&model, net).len(),
        batch: net.batch,
        rollout_err,
        blob_bytes: blob.as_bytes().len(),
    }
}

fn parameters(bundle: &Bundle) -> usize {
    bundle.tensors.iter().filter(|(n, _)| n.starts_with("model.")).map(|(_, t)| t.values.len()).sum()
}

/// Issue targets: with a calibration file drawn like the evaluation inputs, 16-bit activations
/// stay within 2 % relative RMSE of PyTorch at network level, and the blob is at most
/// 1.1 bytes per parameter plus 16 KiB. 8-bit activations are reported, not held to 2 %.
#[test]
fn int8_accuracy_and_size_on_every_fixture() {
    for dir in fixture_dirs() {
        let f = Fixture::load(&dir);
        let bundle = Bundle::load(&dir).unwrap();
        let fmodel_blob = bundle.f32_blob().unwrap();
        let fmodel = fmodel_blob.model().unwrap();
        let calib_file = sfp_export::read_file(&dir.join("calib.safetensors")).unwrap();
        let calib_inputs = sfp_export::GoldenFile::parse(&calib_file, &bundle.config).unwrap();
        let from_file = Calibration::from_net_inputs(&fmodel, calib_inputs.net.as_ref().unwrap()).unwrap();
        let from_sampler = Calibration::from_sampler(&fmodel, 4, 2 * fmodel.config().window as usize, 11).unwrap();
        let budget = (1.1 * parameters(&bundle) as f64) as usize + 16 * 1024;
        for (calibration, calib) in [("calib file", &from_file), ("sampler path", &from_sampler)] {
            for precision in [Precision::Int8x16, Precision::Int8x8] {
                let m = measure(&f, &bundle, calib, precision);
                println!(
                    "{:<18} {:<8} {:<12}: net.velocity rel. RMSE {:6.3} % ({} of {} items on the schedule), \
                     rollout max |action error| {:6.3} % of range, blob {} bytes (budget {budget})",
                    f.name,
                    precision.name(),
                    calibration,
                    100.0 * m.net_rmse,
                    m.scheduled,
                    m.batch,
                    100.0 * m.rollout_err,
                    m.blob_bytes,
                );
                assert!(m.scheduled > 0, "{}: no schedule items to measure", f.name);
                assert!(m.blob_bytes <= budget, "{}: blob {} bytes > budget {budget}", f.name, m.blob_bytes);
                if precision == Precision::Int8x16 && calibration == "calib file" {
                    assert!(m.net_rmse <= 0.02, "{}: int8x16 relative RMSE {} > 2 %", f.name, m.net_rmse);
                }
            }
        }
    }
}

/// The per-layer error report (printed with `--nocapture`): error grows along the walk and
/// ends at the output velocity's error.
#[test]
fn per_layer_error_report() {
    let dir = sfp_tests::fixtures_dir().join("default");
    let f = Fixture::load(&dir);
    let bundle = Bundle::load(&dir).unwrap();
    let fmodel_blob = bundle.f32_blob().unwrap();
    let fmodel = fmodel_blob.model().unwrap();
    let calib_file = sfp_export::read_file(&dir.join("calib.safetensors")).unwrap();
    let calib_inputs = sfp_export::GoldenFile::parse(&calib_file, &bundle.config).unwrap();
    let calib = Calibration::from_net_inputs(&fmodel, calib_inputs.net.as_ref().unwrap()).unwrap();
    let blob = AlignedBytes::new(&quantize_bundle(&bundle, &calib, Precision::Int8x16).unwrap());
    let qmodel = sfp_core::Model::from_blob(blob.as_bytes()).unwrap();
    let rows = sfp_export::report::layer_errors(&fmodel, &qmodel, f.golden.net.as_ref().unwrap()).unwrap();
    for r in &rows {
        println!("{:<14} rel. RMSE {:7.4} %  saturated {:6.3} %", r.site, 100.0 * r.relative_rmse, 100.0 * r.saturated);
    }
    assert_eq!(rows.first().unwrap().site, "Input");
    assert_eq!(rows.last().unwrap().site, "velocity");
    assert!(rows.iter().all(|r| r.relative_rmse.is_finite()));
}

fn small_dir() -> std::path::PathBuf {
    sfp_tests::fixtures_dir().join("small_w8_k5")
}

#[test]
fn empty_calibration_file_is_an_error() {
    let bundle = Bundle::load(&small_dir()).unwrap();
    let blob_bytes = bundle.f32_blob().unwrap();
    let model = blob_bytes.model().unwrap();
    let empty = sfp_export::golden::NetInputs { batch: 0, sample: vec![], timestep: vec![], global_cond: vec![] };
    let err = Calibration::from_net_inputs(&model, &empty).unwrap_err();
    assert!(err.to_string().contains("calibration file has no net.* items"), "{err}");
}

#[test]
fn calibration_file_with_wrong_shapes_is_an_error() {
    // The default fixture's calibration file does not fit the small fixture's config.
    let bundle = Bundle::load(&small_dir()).unwrap();
    let other = sfp_export::read_file(&sfp_tests::fixtures_dir().join("default/calib.safetensors")).unwrap();
    let err = sfp_export::GoldenFile::parse(&other, &bundle.config).unwrap_err();
    assert!(matches!(err, sfp_export::ExportError::IoShape { .. }), "{err}");
}

#[test]
fn constant_zero_activation_gets_the_documented_fallback_scale() {
    // Zero every weight and bias of the first block's FiLM and first conv: its FiLM output is
    // constantly zero, a degenerate range. The exporter must still produce a loadable blob.
    let mut bundle = Bundle::load(&small_dir()).unwrap();
    for (name, t) in bundle.tensors.iter_mut() {
        if name.starts_with("model.down_modules.0.0.cond_encoder") {
            t.values.iter_mut().for_each(|v| *v = 0.0);
        }
    }
    let blob_bytes = bundle.f32_blob().unwrap();
    let model = blob_bytes.model().unwrap();
    let calib = Calibration::from_sampler(&model, 1, 8, 1).unwrap();
    assert_eq!(calib.degenerate_sites(), vec![sfp_core::program::Site::ResFilm(0)]);
    let blob = AlignedBytes::new(&quantize_bundle(&bundle, &calib, Precision::Int8x16).unwrap());
    sfp_core::Model::from_blob(blob.as_bytes()).unwrap();
}

#[test]
fn quantisation_parameters_out_of_range_are_a_typed_error() {
    let bundle = Bundle::load(&small_dir()).unwrap();
    let blob_bytes = bundle.f32_blob().unwrap();
    let model = blob_bytes.model().unwrap();
    let calib = Calibration::from_sampler(&model, 1, 8, 1).unwrap();
    let blob = quantize_bundle(&bundle, &calib, Precision::Int8x16).unwrap();
    // Find the Downsample's requant tensor: the first i32 [cout, 2] entry of the table.
    let parsed = AlignedBytes::new(&blob);
    let b = sfp_core::blob::Blob::parse(parsed.as_bytes()).unwrap();
    let header_end = 16 + u32::from_le_bytes(blob[12..16].try_into().unwrap()) as usize;
    let data_start = header_end.next_multiple_of(16);
    let mut tensors = b.tensors();
    let mut target = None;
    while let Some(entry) = tensors.next_entry() {
        let e = entry.unwrap();
        if e.dtype == sfp_core::blob::DType::I32 as u8 && e.rank == 2 && e.dims[1] == 2 && e.dims[0] > 2 {
            target = Some(data_start + e.offset as usize);
            break;
        }
    }
    let at = target.expect("a requant tensor");
    let mut bad = blob.clone();
    // Shift of channel 0 (second i32) set to 99: outside 1..=62.
    bad[at + 4..at + 8].copy_from_slice(&99i32.to_le_bytes());
    let n = bad.len();
    let crc = sfp_core::blob::CRC.checksum(&bad[..n - 4]);
    bad[n - 4..].copy_from_slice(&crc.to_le_bytes());
    let err = sfp_core::Model::from_blob(AlignedBytes::new(&bad).as_bytes()).map(|_| ()).unwrap_err();
    assert!(matches!(err, sfp_core::Error::QuantParam { .. }), "{err}");
    assert!(err.to_string().contains("requant"), "{err}");
}

/// A Mish table with a non-zero entry below 2^-60 in magnitude, subnormal or not (Mish on the
/// table's range is never that small but at 0; the Helium kernels flush subnormals, and their
/// bit-exactness relies on it), is refused at load.
#[test]
fn a_tiny_mish_table_entry_is_a_typed_error() {
    let bundle = Bundle::load(&small_dir()).unwrap();
    let blob_bytes = bundle.f32_blob().unwrap();
    let model = blob_bytes.model().unwrap();
    let calib = Calibration::from_sampler(&model, 1, 8, 1).unwrap();
    let blob = quantize_bundle(&bundle, &calib, Precision::Int8x16).unwrap();
    let parsed = AlignedBytes::new(&blob);
    let b = sfp_core::blob::Blob::parse(parsed.as_bytes()).unwrap();
    let header_end = 16 + u32::from_le_bytes(blob[12..16].try_into().unwrap()) as usize;
    let data_start = header_end.next_multiple_of(16);
    let mut tensors = b.tensors();
    let mut table = None;
    while let Some(entry) = tensors.next_entry() {
        let e = entry.unwrap();
        let len = sfp_core::quant::MishTable::LEN as u32;
        if e.dtype == sfp_core::blob::DType::F32 as u8 && e.rank == 1 && e.dims[0] == len {
            table = Some(data_start + e.offset as usize);
            break;
        }
    }
    let at = table.expect("the Mish table") + 4 * 5;
    for tiny in [1e-40f32, -1e-30, 0.5 * sfp_core::tensor::MISH_TABLE_FLOOR] {
        let mut bad = blob.clone();
        bad[at..at + 4].copy_from_slice(&tiny.to_le_bytes());
        let n = bad.len();
        let crc = sfp_core::blob::CRC.checksum(&bad[..n - 4]);
        bad[n - 4..].copy_from_slice(&crc.to_le_bytes());
        let err = sfp_core::Model::from_blob(AlignedBytes::new(&bad).as_bytes()).map(|_| ()).unwrap_err();
        let table = sfp_core::tensor::TensorPath::MishTable;
        assert!(matches!(err, sfp_core::Error::QuantParam { path } if path == table), "{tiny}: {err}");
        assert!(err.to_string().contains("mish_table"), "{err}");
    }
    // Zero and the floor itself load.
    for fine in [0.0f32, sfp_core::tensor::MISH_TABLE_FLOOR] {
        let mut good = blob.clone();
        good[at..at + 4].copy_from_slice(&fine.to_le_bytes());
        let n = good.len();
        let crc = sfp_core::blob::CRC.checksum(&good[..n - 4]);
        good[n - 4..].copy_from_slice(&crc.to_le_bytes());
        sfp_core::Model::from_blob(AlignedBytes::new(&good).as_bytes()).unwrap();
    }
}

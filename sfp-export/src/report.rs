//! Per-layer error of a quantised blob against its f32 bundle: where the error comes from.

use std::collections::BTreeMap;

use sfp_core::exec::Observer;
use sfp_core::program::Site;
use sfp_core::quant::Activation;
use sfp_core::Model;

use crate::error::Result;
use crate::golden::NetInputs;

/// Every site's values of every evaluation, dequantised for quantised networks.
#[derive(Default)]
struct Recorder {
    values: BTreeMap<Site, Vec<f32>>,
    saturated: BTreeMap<Site, usize>,
}

impl Observer for Recorder {
    fn observe(&mut self, site: Site, values: &[f32]) {
        self.values.entry(site).or_default().extend_from_slice(values);
    }

    fn observe_quantized<A: Activation>(&mut self, site: Site, values: &[A], scale: f32) {
        self.values.entry(site).or_default().extend(values.iter().map(|q| q.widen() as f32 * scale));
        *self.saturated.entry(site).or_default() += values.iter().filter(|q| q.widen().abs() == A::MAX).count();
    }
}

/// One site's error: the quantised network's value against the f32 network's on the same
/// input (errors accumulate down the network, so growth between rows shows the culprit).
#[derive(Clone, Debug)]
pub struct SiteError {
    /// The site (`Site::Debug` form), or `velocity` for the output.
    pub site: String,
    /// `‖q − f‖ / ‖f‖` over all items.
    pub relative_rmse: f32,
    /// Fraction of values at the saturation limit of the integer range.
    pub saturated: f32,
}

/// Runs both models on every schedule-vector item of `net` and compares them site by site;
/// the last row is the output velocity.
pub fn layer_errors(f32_model: &Model<'_>, q_model: &Model<'_>, net: &NetInputs) -> Result<Vec<SiteError>> {
    let cfg = f32_model.config();
    let (wd, w, hc) = (cfg.window_len(), cfg.window as usize, cfg.global_cond_dim() as usize);
    let (mut fr, mut qr) = (Recorder::default(), Recorder::default());
    let mut fs = vec![0.0; f32_model.scratch_len()];
    let mut qs = vec![0.0; q_model.scratch_len()];
    let (mut fv, mut qv) = (vec![0.0; wd], vec![0.0; wd]);
    let (mut f_out, mut q_out) = (Vec::new(), Vec::new());
    for i in 0..net.batch {
        let t = &net.timestep[i * w..(i + 1) * w];
        let Ok(index) = q_model.schedule_index(t) else { continue };
        let sample = sfp_core::window::RingView::contiguous(&net.sample[i * wd..(i + 1) * wd], cfg.action_dim as usize);
        let gc = &net.global_cond[i * hc..(i + 1) * hc];
        f32_model.evaluate_observed(sample, t, Some(index), gc, &mut fs, &mut fv, &mut fr)?;
        q_model.evaluate_observed(sample, t, Some(index), gc, &mut qs, &mut qv, &mut qr)?;
        f_out.extend_from_slice(&fv);
        q_out.extend_from_slice(&qv);
    }
    let rmse = |q: &[f32], f: &[f32]| {
        let err: f64 = q.iter().zip(f).map(|(a, b)| ((a - b) as f64).powi(2)).sum();
        let norm: f64 = f.iter().map(|b| (*b as f64).powi(2)).sum();
        (err / norm.max(f64::MIN_POSITIVE)).sqrt() as f32
    };
    // Sites in the order the forward pass reaches them.
    let sites = q_model.program().layers().iter().flat_map(|l| l.sites());
    let sites: Vec<Site> = sites.filter(|s| qr.values.contains_key(s) && fr.values.contains_key(s)).collect();
    let mut rows: Vec<SiteError> = sites
        .iter()
        .map(|site| {
            let (q, f) = (&qr.values[site], &fr.values[site]);
            let saturated = qr.saturated.get(site).copied().unwrap_or(0) as f32 / q.len().max(1) as f32;
            SiteError { site: format!("{site:?}"), relative_rmse: rmse(q, f), saturated }
        })
        .collect();
    rows.push(SiteError { site: "velocity".into(), relative_rmse: rmse(&q_out, &f_out), saturated: 0.0 });
    Ok(rows)
}

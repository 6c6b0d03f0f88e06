//! Contact and slip detection after Dong, Ma, Rodriguez et al. (ICRA 2019): the markers that
//! moved (the contact region) are fitted with a robust 2D rigid transform; where the object
//! sticks they follow it, so slip shows as markers that deviate from the fit. The decision is a
//! count of deviating markers against a threshold.

use crate::config::TrackerConfig;
use crate::knn::median;
pub use crate::rigid::{fit_rigid, Rigid};

/// The decision for one frame and its evidence.
#[derive(Debug, Clone, PartialEq)]
pub struct SlipDecision {
    /// Mean displacement magnitude of tracked markers above `contact_threshold_px`.
    pub contact: bool,
    /// Contact and at least `slip_count` markers deviate from the rigid fit.
    pub slip: bool,
    /// Markers of the moving region whose residual exceeds `slip_residual_px`.
    pub deviating: u32,
    /// Per marker: distance (px) from the rigid fit, NaN outside the moving region or lost.
    pub residual: Vec<f32>,
    /// Per marker: in the moving region and within `slip_residual_px` of the fit.
    pub stick: Vec<bool>,
    /// The rigid fit: rotation (rad) and translation (px) about the reference centroid of the
    /// inliers.
    pub fit: Rigid,
}

/// Contact and slip of one frame from the reference and current marker positions.
pub fn detect_slip(
    reference: &[[f32; 2]],
    current: &[[f32; 2]],
    tracked: &[bool],
    cfg: &TrackerConfig,
) -> SlipDecision {
    let m = reference.len();
    let mag: Vec<f32> = (0..m)
        .map(|i| {
            let d = [
                current[i][0] - reference[i][0],
                current[i][1] - reference[i][1],
            ];
            (d[0] * d[0] + d[1] * d[1]).sqrt()
        })
        .collect();
    let n_tracked = tracked.iter().filter(|&&t| t).count();
    let mean_mag = if n_tracked > 0 {
        (0..m).filter(|&i| tracked[i]).map(|i| mag[i]).sum::<f32>() / n_tracked as f32
    } else {
        0.0
    };
    let contact = mean_mag > cfg.contact_threshold_px;
    let active: Vec<bool> = (0..m)
        .map(|i| tracked[i] && mag[i] > cfg.active_threshold_px)
        .collect();
    let n_active = active.iter().filter(|&&a| a).count();
    let mut residual = vec![f32::NAN; m];
    let mut stick = vec![false; m];
    if n_active < 3 {
        return SlipDecision {
            contact,
            slip: false,
            deviating: 0,
            residual,
            stick,
            fit: Rigid::default(),
        };
    }
    // Robust fit: refit on the markers within max(threshold, median residual), which keeps at
    // least half of the moving region, so the stick region (the majority) wins.
    let mut inlier = active.clone();
    let mut fit = fit_rigid(reference, current, &inlier);
    let mut res_active: Vec<f32> = Vec::with_capacity(n_active);
    for _ in 0..5 {
        res_active.clear();
        let tf = fit.transform();
        for i in 0..m {
            if active[i] {
                let q = tf(reference[i]);
                residual[i] =
                    ((q[0] - current[i][0]).powi(2) + (q[1] - current[i][1]).powi(2)).sqrt();
                res_active.push(residual[i]);
            }
        }
        let cut = cfg.slip_residual_px.max(median(&mut res_active));
        let mut changed = false;
        for i in 0..m {
            let keep = active[i] && residual[i] <= cut;
            changed |= keep != inlier[i];
            inlier[i] = keep;
        }
        if !changed {
            break;
        }
        fit = fit_rigid(reference, current, &inlier);
    }
    let mut deviating = 0u32;
    let tf = fit.transform();
    for i in 0..m {
        if active[i] {
            let q = tf(reference[i]);
            residual[i] = ((q[0] - current[i][0]).powi(2) + (q[1] - current[i][1]).powi(2)).sqrt();
            if residual[i] > cfg.slip_residual_px {
                deviating += 1;
            } else {
                stick[i] = true;
            }
        }
    }
    SlipDecision {
        contact,
        slip: contact && deviating as usize >= cfg.slip_count,
        deviating,
        residual,
        stick,
        fit,
    }
}

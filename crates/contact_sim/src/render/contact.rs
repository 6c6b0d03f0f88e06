//! A frame's geometry and ground truth: depth, patch statistics, Coulomb stick/slip, shear
//! grids and the displaced marker positions.

use super::{FrameStats, Renderer, Scratch};
use crate::geometry::{patch_stats, rasterize_depth, CellBox, ObjectModel, Pose};
use crate::shear::{bilinear_f32, bilinear_vec, coulomb, Motion};

impl Renderer {
    /// Depth, patch statistics, stick/slip, shear grids and marker positions (`s.pos`) of a
    /// frame, into the scratch.
    #[inline(always)]
    pub(super) fn frame_geometry(
        &self,
        model: &ObjectModel,
        pose: &Pose,
        grasp: &Pose,
        s: &mut Scratch,
    ) -> (Option<CellBox>, FrameStats, Motion) {
        let cfg = &self.cfg;
        let (grid, sgrid) = (&self.grid, &self.sgrid);
        let mpp = cfg.metres_per_pixel();
        s.depth.iter_mut().for_each(|v| *v = 0.0);
        let bbox = rasterize_depth(model, pose, grid, &mut s.depth, &mut s.surf);
        let ps = patch_stats(&s.depth, grid, bbox, cfg);
        let motion = Motion::new(pose, grasp);
        let limit_k = cfg.friction * cfg.stiffness_ratio;
        let mut stats = FrameStats {
            contact: ps.area > 0.0,
            area: ps.area,
            centroid: ps.centroid,
            max_depth: ps.max_depth,
            normal_force: ps.normal_force,
            ..Default::default()
        };
        // Stick/slip over the contact cells.
        if let Some(b) = bbox {
            // Branch-free counts (they vectorise); the same test per cell as a plain loop.
            let (mut n, mut slipping) = (0usize, 0usize);
            for j in b.j0..=b.j1 {
                let row = &s.depth[j * grid.nx + b.i0..j * grid.nx + b.i1 + 1];
                let y = grid.y0 + j as f64 * grid.cell;
                for (t, &d) in row.iter().enumerate() {
                    let d = d as f64;
                    // The cell centre (as `cell_centre`, through i32 so that it vectorises).
                    let x = grid.x0 + (b.i0 + t) as i32 as f64 * grid.cell;
                    let u = motion.at(x, y);
                    let lim = limit_k * d;
                    let inside = d > 0.0;
                    n += inside as usize;
                    slipping += (inside && u[0] * u[0] + u[1] * u[1] > lim * lim) as usize;
                }
            }
            if n > 0 {
                stats.slip_fraction = slipping as f64 / n as f64;
                stats.slip = stats.slip_fraction > cfg.slip_area_fraction;
            }
            s.shear.compute(&s.depth, grid, sgrid, b, &motion, cfg);
        } else {
            s.shear.clear();
        }
        // Markers.
        let mut pos = std::mem::take(&mut s.pos);
        pos.clear();
        for (k, p) in self.ref_markers.iter().enumerate() {
            let u = if bbox.is_some() {
                self.displacement_at(s, &motion, p[0], p[1])
            } else {
                [0.0; 2]
            };
            let px = [
                self.ref_markers_px[k][0] as f64 + u[0] / mpp,
                self.ref_markers_px[k][1] as f64 + u[1] / mpp,
            ];
            pos.push(px);
        }
        s.pos = pos;
        (bbox, stats, motion)
    }

    /// Gel displacement (m) at pad point (x, y) for the frame whose grids are in `s`.
    #[inline(always)]
    pub(super) fn displacement_at(&self, s: &Scratch, motion: &Motion, x: f64, y: f64) -> [f64; 2] {
        let d = bilinear_f32(&s.depth, &self.grid, x, y);
        let base = if d > 0.0 {
            coulomb(
                motion.at(x, y),
                self.cfg.friction * self.cfg.stiffness_ratio * d,
            )
            .0
        } else {
            bilinear_vec(&s.shear.field, &self.sgrid, x, y)
        };
        let dil = bilinear_vec(&s.shear.dilation, &self.sgrid, x, y);
        [base[0] + dil[0], base[1] + dil[1]]
    }
}

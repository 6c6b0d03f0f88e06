//! The reference marker set and the per-frame tracker: the tracker's data and its construction
//! from a reference frame. The work is split by what it does:
//! `window_sums` and `darkest` are the pixel kernels (portable and AVX2) of one marker's
//! search window, `search` follows every marker through one frame, `recovery` re-tracks a
//! frame whose whole grid jumped, `sequence` carries the tracking from frame to frame (and
//! chunk to chunk), and `analysis` turns tracked positions into flow, summaries and slip.

mod analysis;
mod darkest;
mod edge;
mod recovery;
mod search;
mod sequence;
mod window_sums;

pub use analysis::TrackOutput;
pub use sequence::TrackState;

use crate::config::TrackerConfig;
use crate::detect::{detect, Detection, DotModel};
use crate::error::TrackError;
use crate::flow::FlowInterp;
use crate::frame::Frame;
use crate::grid;
use crate::grid_estimate::{self, GridEstimate};

/// Markers of the reference (no-contact) frame.
#[derive(Debug, Clone, PartialEq)]
pub struct MarkerSet {
    /// Subpixel positions (x, y) in pixels.
    pub positions: Vec<[f32; 2]>,
    /// Grid row of each marker (0 at the top), -1 where the grid walk did not reach it.
    pub rows: Vec<i32>,
    /// Grid column of each marker (0 at the left), -1 where not reached.
    pub cols: Vec<i32>,
    /// Lattice spacing, pixels.
    pub spacing: f32,
    /// Marker half extent (x, y), pixels.
    pub half_size: (f32, f32),
    /// Number of dot pairs merged into single markers at detection.
    pub merged_pairs: usize,
    /// Markers the frame's border cuts (their centres fitted to the visible part); they
    /// follow the whole ones in `positions`.
    pub cut: Vec<bool>,
    /// The shape of a marker's dots, measured on the whole markers.
    pub dots: DotModel,
}

/// Tracks the markers of one reference frame through sequences of frames of the same size.
#[derive(Debug, Clone)]
pub struct Tracker {
    cfg: TrackerConfig,
    width: usize,
    height: usize,
    reference: MarkerSet,
    /// Per marker: the plane below which a pixel counts as ink, in 1/256 intensity units
    /// (0..=765 scale): `base + gx * (x - x_ref) + gy * (y - y_ref)`, from the background
    /// around the marker's reference position, so that steep vignetting does not pull the
    /// centroid toward the dark edge of the sensor.
    thr: Vec<Plane>,
    /// Per marker: dark mass in the reference frame.
    ref_mass: Vec<f32>,
    hx: i32,
    hy: i32,
    /// Markers are double dots side by side: each dot weighs equally in the centre.
    pairs: bool,
    /// The shape of one marker, for the centres of markers cut by the border.
    dots: DotModel,
    /// Processing order: breadth-first from the central marker over the neighbour graph.
    order: Vec<u32>,
    nbr_start: Vec<u32>,
    nbr: Vec<u32>,
    /// Per marker: its neighbours that come before it in `order` (found earlier in the same
    /// frame), as ranges of `prior`.
    prior_start: Vec<u32>,
    prior: Vec<u32>,
    /// Markers on the shortest grid line (the fewer of the grid's rows and columns).
    line_len: usize,
    interp: FlowInterp,
}

#[derive(Debug, Clone, Copy)]
struct Plane {
    base: i32,
    gx: i32,
    gy: i32,
    x: f32,
    y: f32,
}

impl Tracker {
    /// Builds a tracker from a no-contact frame: detection, grid, neighbours, flow weights.
    pub fn from_reference(frame: &Frame, cfg: TrackerConfig) -> Result<Tracker, TrackError> {
        let det = detect(frame, &cfg)?;
        Self::from_detection(frame, cfg, &det)
    }

    /// Builds a tracker from an existing detection of `frame`.
    pub fn from_detection(
        frame: &Frame,
        cfg: TrackerConfig,
        det: &Detection,
    ) -> Result<Tracker, TrackError> {
        cfg.validate()?;
        let (w, h) = (frame.width(), frame.height());
        let spacing = det.spacing;
        let inner: Vec<_> = det.markers.iter().filter(|b| !b.border).collect();
        if inner.len() < 4 || spacing.is_nan() || spacing < 3.0 {
            return Err(TrackError::NoMarkers(format!(
                "found {} markers (spacing {spacing:.1} px) in the {w}x{h} reference frame; \
                 at least 4 are needed",
                inner.len()
            )));
        }
        let (rx, ry) = det.half_size;
        let margin_auto = (0.06 * spacing).max(1.5);
        let margin = cfg.search_margin.unwrap_or(margin_auto);
        // The window reaches rx + margin but never the nearest neighbour's ink.
        let cap = |r: f32| (spacing - r - 1.0).max(r + 1.0);
        let hx = (rx + margin).min(cap(rx)).ceil().clamp(1.0, 63.0) as i32;
        let hy = (ry + margin).min(cap(ry)).ceil().clamp(1.0, 63.0) as i32;
        let keep = 1.0 - cfg.dark_threshold;
        let bg = det.background.refine(frame, cfg.dark_threshold);
        let mut t = Tracker {
            cfg: cfg.clone(),
            width: w,
            height: h,
            reference: MarkerSet {
                positions: vec![],
                rows: vec![],
                cols: vec![],
                spacing,
                half_size: det.half_size,
                merged_pairs: det.merged_pairs,
                cut: vec![],
                dots: DotModel {
                    radius: ry,
                    offset: [0.0, 0.0],
                    pairs: false,
                },
            },
            thr: vec![],
            ref_mass: vec![],
            hx,
            hy,
            pairs: cfg.double_dots != Some(false)
                && (det.merged_pairs * 3 >= inner.len() || rx >= 1.6 * ry),
            dots: DotModel {
                radius: ry,
                offset: [0.0, 0.0],
                pairs: false,
            },
            order: vec![],
            nbr_start: vec![],
            nbr: vec![],
            prior_start: vec![],
            prior: vec![],
            line_len: 1,
            interp: FlowInterp::new(&[], 1.0, w, h, 1, 1, 1),
        };
        // Refine every detection with the tracker's own estimator, so that reference and
        // tracked positions share its (small) biases.
        let mut positions = Vec::new();
        for b in inner {
            let g = bg.gradient(b.x, b.y, (hx as f32).max(2.0));
            let thr = Plane {
                base: (256.0 * keep * bg.at(b.x, b.y)).round() as i32,
                gx: (256.0 * keep * g[0]).round() as i32,
                gy: (256.0 * keep * g[1]).round() as i32,
                x: b.x,
                y: b.y,
            };
            if let Some(win) = t.locate(frame, [b.x, b.y], thr) {
                // Two detections that settle on the same marker (the dots of a pair the merge
                // left apart at the border) make one marker.
                let twin = positions.iter().any(|q: &[f32; 2]| {
                    (q[0] - win.x).powi(2) + (q[1] - win.y).powi(2) < (0.3 * spacing).powi(2)
                });
                if t.inside([win.x, win.y]) && win.mass > 0.0 && !twin {
                    positions.push([win.x, win.y]);
                    t.thr.push(thr);
                    t.ref_mass.push(win.mass);
                }
            }
        }
        if positions.len() < 4 {
            return Err(TrackError::NoMarkers(format!(
                "only {} markers lie fully inside the {w}x{h} reference frame; at least 4 are needed",
                positions.len()
            )));
        }
        t.dots = t.measure_dots(frame, &positions, &t.thr, t.pairs);
        t.reference.dots = t.dots;
        let mut cut = vec![false; positions.len()];
        if cfg.edge_markers {
            // Markers the border cuts: every detection near the border that no whole marker
            // took, its centre fitted to its visible part.
            for b in &det.markers {
                let p0 = [b.x, b.y];
                if !t.near_border(p0) {
                    continue;
                }
                let g = bg.gradient(b.x, b.y, (hx as f32).max(2.0));
                let thr = Plane {
                    base: (256.0 * keep * bg.at(b.x, b.y)).round() as i32,
                    gx: (256.0 * keep * g[0]).round() as i32,
                    gy: (256.0 * keep * g[1]).round() as i32,
                    x: b.x,
                    y: b.y,
                };
                let start = t.locate(frame, p0, thr).map_or(p0, |w| [w.x, w.y]);
                let Some(c) = t.fit_cut(frame, start, &thr) else {
                    continue;
                };
                let twin = positions.iter().any(|q: &[f32; 2]| {
                    (q[0] - c[0]).powi(2) + (q[1] - c[1]).powi(2) < (0.5 * spacing).powi(2)
                });
                if twin {
                    continue;
                }
                let mass = t.centroid(frame, c, hx, hy, thr).mass;
                positions.push(c);
                t.thr.push(thr);
                t.ref_mass.push(mass.max(1.0));
                // The reference position is where tracking the reference frame itself puts
                // the marker (the fit depends a little on where it starts).
                let i = positions.len() - 1;
                for _ in 0..4 {
                    match t.find(frame, i, positions[i], false) {
                        Some(p) if p != positions[i] => positions[i] = p,
                        _ => break,
                    }
                }
                cut.push(!t.inside(positions[i]));
            }
        }
        t.reference.cut = cut;
        let nbrs = grid::neighbors(&positions, spacing);
        let (rows, cols) = grid::rows_cols(&positions, &nbrs, spacing);
        // Raster order over the grid (row by row, left to right): each marker's prediction can
        // use its left and upper neighbours, found earlier in the same frame, and the windows
        // of consecutive markers share image rows, so memory is read nearly sequentially.
        // Markers the grid walk did not place follow, by position.
        let n = positions.len();
        let mut order: Vec<u32> = (0..n as u32).collect();
        order.sort_by(|&a, &b| {
            let (a, b) = (a as usize, b as usize);
            let key = |i: usize| (rows[i] < 0, rows[i], cols[i]);
            key(a).cmp(&key(b)).then_with(|| {
                let pa = (positions[a][1] / spacing).round();
                let pb = (positions[b][1] / spacing).round();
                pa.total_cmp(&pb)
                    .then(positions[a][0].total_cmp(&positions[b][0]))
            })
        });
        let mut nbr_start = vec![0u32];
        let mut nbr = Vec::new();
        for list in &nbrs {
            nbr.extend_from_slice(list);
            nbr_start.push(nbr.len() as u32);
        }
        t.interp = FlowInterp::new(
            &positions,
            spacing,
            w,
            h,
            cfg.flow_grid.0,
            cfg.flow_grid.1,
            cfg.flow_neighbors,
        );
        let span = |v: &[i32]| {
            let hi = v.iter().copied().max().unwrap_or(-1);
            (hi + 1).max(1) as usize
        };
        t.line_len = span(&rows).min(span(&cols));
        t.reference.positions = positions;
        t.reference.rows = rows;
        t.reference.cols = cols;
        let mut rank = vec![0usize; n];
        for (k, &i) in order.iter().enumerate() {
            rank[i as usize] = k;
        }
        let mut prior_start = vec![0u32];
        let mut prior = Vec::new();
        for (i, list) in nbrs.iter().enumerate() {
            prior.extend(list.iter().filter(|&&j| rank[j as usize] < rank[i]));
            prior_start.push(prior.len() as u32);
        }
        t.nbr_start = nbr_start;
        t.nbr = nbr;
        t.prior_start = prior_start;
        t.prior = prior;
        t.order = order;
        Ok(t)
    }

    pub fn reference(&self) -> &MarkerSet {
        &self.reference
    }
    pub fn config(&self) -> &TrackerConfig {
        &self.cfg
    }
    pub fn width(&self) -> usize {
        self.width
    }
    pub fn height(&self) -> usize {
        self.height
    }
    pub fn n_markers(&self) -> usize {
        self.reference.positions.len()
    }
    /// What the reference frame says about the sensor's grid (computed at each call).
    pub fn grid_estimate(&self) -> GridEstimate {
        let r = &self.reference;
        grid_estimate::estimate(
            &r.positions,
            &r.rows,
            &r.cols,
            &r.cut,
            r.spacing,
            r.half_size,
            &r.dots,
            (self.width, self.height),
        )
    }
    /// Half sizes (x, y) of the search window, pixels.
    pub fn window(&self) -> (i32, i32) {
        (self.hx, self.hy)
    }

    fn neighbors(&self, i: usize) -> &[u32] {
        &self.nbr[self.nbr_start[i] as usize..self.nbr_start[i + 1] as usize]
    }

    /// The neighbours of `i` found before it in each frame (see `order`).
    fn prior_neighbors(&self, i: usize) -> &[u32] {
        &self.prior[self.prior_start[i] as usize..self.prior_start[i + 1] as usize]
    }

    /// Whether a marker centred at `p` lies fully inside the image.
    #[inline]
    fn inside(&self, p: [f32; 2]) -> bool {
        let (rx, ry) = self.reference.half_size;
        p[0] - rx >= 0.0
            && p[1] - ry >= 0.0
            && p[0] + rx <= (self.width - 1) as f32
            && p[1] + ry <= (self.height - 1) as f32
    }
}

//! The 2D rigid (Kabsch) fit of matched point sets, shared by the per-frame flow summaries
//! ([`crate::flow::summarize`]) and the slip detector ([`crate::slip::detect_slip`]).

/// Centroids and Kabsch sums of the pairs `reference[i] -> current[i]` of a mask, in f64.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct KabschSums {
    /// Pairs used.
    pub(crate) n: f64,
    /// Centroid of the reference points.
    pub(crate) cp: [f64; 2],
    /// Centroid of the current points.
    pub(crate) cq: [f64; 2],
    /// Sum over the pairs of `p . q` of the centred points.
    pub(crate) dot: f64,
    /// Sum over the pairs of `p x q` (z component) of the centred points.
    pub(crate) cross: f64,
}

impl KabschSums {
    /// The best rotation (rad) of the centred reference points onto the current ones.
    pub(crate) fn angle(&self) -> f64 {
        self.cross.atan2(self.dot)
    }
}

/// The centroids and Kabsch sums of the markers in `mask`; `None` when the mask is empty.
pub(crate) fn kabsch_sums(
    reference: &[[f32; 2]],
    current: &[[f32; 2]],
    mask: &[bool],
) -> Option<KabschSums> {
    let (mut n, mut sp, mut sq) = (0f64, [0f64; 2], [0f64; 2]);
    for i in 0..reference.len() {
        if mask[i] {
            n += 1.0;
            for a in 0..2 {
                sp[a] += reference[i][a] as f64;
                sq[a] += current[i][a] as f64;
            }
        }
    }
    if n == 0.0 {
        return None;
    }
    let cp = [sp[0] / n, sp[1] / n];
    let cq = [sq[0] / n, sq[1] / n];
    let (mut dot, mut cross) = (0f64, 0f64);
    for i in 0..reference.len() {
        if mask[i] {
            let p = [
                reference[i][0] as f64 - cp[0],
                reference[i][1] as f64 - cp[1],
            ];
            let q = [current[i][0] as f64 - cq[0], current[i][1] as f64 - cq[1]];
            dot += p[0] * q[0] + p[1] * q[1];
            cross += p[0] * q[1] - p[1] * q[0];
        }
    }
    Some(KabschSums {
        n,
        cp,
        cq,
        dot,
        cross,
    })
}

/// A 2D rigid motion `q = R(theta) (p - centre) + centre + t`.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Rigid {
    pub theta: f32,
    pub t: [f32; 2],
    pub centre: [f32; 2],
}

impl Rigid {
    pub fn apply(&self, p: [f32; 2]) -> [f32; 2] {
        self.transform()(p)
    }

    /// The motion as a function, with its sine and cosine computed once.
    pub fn transform(&self) -> impl Fn([f32; 2]) -> [f32; 2] {
        let (s, c) = self.theta.sin_cos();
        let (ce, t) = (self.centre, self.t);
        move |p| {
            let d = [p[0] - ce[0], p[1] - ce[1]];
            [
                c * d[0] - s * d[1] + ce[0] + t[0],
                s * d[0] + c * d[1] + ce[1] + t[1],
            ]
        }
    }
}

/// Least-squares rigid fit of `reference -> current` over the markers in `mask`.
pub fn fit_rigid(reference: &[[f32; 2]], current: &[[f32; 2]], mask: &[bool]) -> Rigid {
    let Some(k) = kabsch_sums(reference, current, mask) else {
        return Rigid::default();
    };
    let (cp, cq) = (k.cp, k.cq);
    Rigid {
        theta: if k.n >= 2.0 { k.angle() as f32 } else { 0.0 },
        t: [(cq[0] - cp[0]) as f32, (cq[1] - cp[1]) as f32],
        centre: [cp[0] as f32, cp[1] as f32],
    }
}

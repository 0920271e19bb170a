//! The SIMD kernel: W rays in lockstep with masked execution, the CPU analogue of the 32-wide
//! warps of Aila & Laine, *Understanding the Efficiency of Ray Traversal on GPUs* (HPG 2009),
//! as used for the "SIMD" column of Aila, Karras & Laine (HPG 2013).
//!
//! **While-while**: (a) inner phase: every lane that holds an inner node tests both child
//! boxes and moves on (enter the nearer hit child, push the farther, pop when both miss);
//! a lane that reaches a leaf stops; the phase repeats until no lane holds an inner node;
//! (b) leaf phase: every lane with a leaf tests one triangle per step; a lane whose leaf is
//! done pops, and goes on in this phase if it popped a leaf; repeat (a)+(b) until every lane
//! is done. **Speculative while-while**: in (a), a lane that reaches its first leaf parks it
//! and keeps traversing; the phase ends when every traversing lane has parked a leaf.
//!
//! Every step computes all W lanes (inactive lanes on a dummy node or triangle, results
//! discarded), so a step costs the same however many lanes are active. Steps and active lanes
//! are counted per phase ([`SimdStats`]). Each lane does exactly the scalar kernel's work in
//! the same order, so hits (and, for while-while, the counters) equal the scalar kernel's.
//! Lanes are plain `[f32; W]` arrays; the same code is compiled for AVX-512, AVX2 and a
//! portable target and chosen at run time. Default W = 32; 8 and 16 are also compiled.
//! The per-lane decisions after a step (which child, push, pop, park) visit only the active
//! lanes (a bit mask, not a branch per lane) and choose the child with selects, as the scalar
//! kernel does.

#![allow(clippy::needless_range_loop)] // lane loops index several lane arrays at once

use crate::counters::RayCounters;
use crate::layout::{ChildRef, TraceLayout};
use crate::rays::{Query, Ray, RaySet};
use crate::scalar::{fmax, fmin, Hit, StackEntry, TraceResult};
use crate::triangle::{closer, intersect, plane_distance, RayPre, HIT_SLACK};
use serde::{Deserialize, Serialize};

/// The lockstep schedule (module header): while-while or speculative while-while.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SimdVariant {
    /// Inner and leaf phases alternate for the whole packet.
    WhileWhile,
    /// A lane that reaches its first leaf parks it and keeps traversing.
    Speculative,
}

impl SimdVariant {
    /// `while_while` (`while-while`, `ww`) or `speculative` (`spec`).
    pub fn parse(s: &str) -> Option<SimdVariant> {
        match s {
            "while_while" | "while-while" | "ww" => Some(SimdVariant::WhileWhile),
            "speculative" | "spec" => Some(SimdVariant::Speculative),
            _ => None,
        }
    }
    /// The variant's name (`while_while`, `speculative`).
    pub fn name(&self) -> &'static str {
        match self {
            SimdVariant::WhileWhile => "while_while",
            SimdVariant::Speculative => "speculative",
        }
    }
}

/// The instruction set the lane loops are compiled for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Isa {
    /// Plain Rust, whatever instructions the compiler's baseline for this CPU family gives.
    Portable,
    /// AVX2 with FMA ([`AVX2_FEATURES`]).
    Avx2,
    /// AVX-512 F/BW/VL ([`AVX512_FEATURES`]).
    Avx512,
}

impl Isa {
    /// Every ISA this CPU runs, best last.
    pub fn available() -> Vec<Isa> {
        [Isa::Portable, Isa::Avx2, Isa::Avx512].into_iter().filter(|i| i.supported()).collect()
    }
    /// Whether this CPU has every feature the ISA's compiled paths enable
    /// ([`AVX2_FEATURES`], [`AVX512_FEATURES`]).
    pub fn supported(&self) -> bool {
        match self {
            Isa::Portable => true,
            Isa::Avx2 => cpu_has_all(AVX2_FEATURES),
            Isa::Avx512 => cpu_has_all(AVX512_FEATURES),
        }
    }
    /// The best ISA this CPU runs.
    pub fn best() -> Isa {
        *Isa::available().last().unwrap()
    }
    /// The ISA's name (`portable`, `avx2`, `avx512`).
    pub fn name(&self) -> &'static str {
        match self {
            Isa::Portable => "portable",
            Isa::Avx2 => "avx2",
            Isa::Avx512 => "avx512",
        }
    }
}

/// The features the AVX2 paths (these lane loops and the scalar kernel's AVX2 + FMA
/// compilation) are compiled with: `#[target_feature]` lists the same names.
pub const AVX2_FEATURES: &[&str] = &["avx", "avx2", "fma", "bmi1", "bmi2", "popcnt"];
/// The features the AVX-512 lane loops are compiled with.
pub const AVX512_FEATURES: &[&str] =
    &["avx", "avx2", "fma", "bmi1", "bmi2", "popcnt", "avx512f", "avx512bw", "avx512vl"];

/// True when the CPU reports every one of `features` (names as in `is_x86_feature_detected!`);
/// always false off x86-64.
pub fn cpu_has_all(features: &[&str]) -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        features.iter().all(|f| match *f {
            "avx" => is_x86_feature_detected!("avx"),
            "avx2" => is_x86_feature_detected!("avx2"),
            "fma" => is_x86_feature_detected!("fma"),
            "bmi1" => is_x86_feature_detected!("bmi1"),
            "bmi2" => is_x86_feature_detected!("bmi2"),
            "popcnt" => is_x86_feature_detected!("popcnt"),
            "avx512f" => is_x86_feature_detected!("avx512f"),
            "avx512bw" => is_x86_feature_detected!("avx512bw"),
            "avx512vl" => is_x86_feature_detected!("avx512vl"),
            _ => false,
        })
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = features;
        false
    }
}

/// Supported packet widths.
pub const WIDTHS: [usize; 3] = [8, 16, 32];

/// Lockstep statistics: steps per phase and active lanes summed over the steps.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SimdStats {
    /// Lanes per packet (W).
    pub width: usize,
    /// Packets traced.
    pub packets: u64,
    /// Inner-phase steps, summed over packets.
    pub inner_steps: u64,
    /// Lanes doing work in inner-phase steps, summed over the steps.
    pub inner_active_lanes: u64,
    /// Leaf-phase steps (one triangle test per lane each), summed over packets.
    pub leaf_steps: u64,
    /// Lanes doing work in leaf-phase steps, summed over the steps.
    pub leaf_active_lanes: u64,
}

impl SimdStats {
    /// Fraction of lanes doing work in inner-node steps.
    pub fn inner_utilisation(&self) -> f64 {
        ratio(self.inner_active_lanes, self.inner_steps * self.width as u64)
    }
    /// Fraction of lanes doing work in leaf (triangle) steps.
    pub fn leaf_utilisation(&self) -> f64 {
        ratio(self.leaf_active_lanes, self.leaf_steps * self.width as u64)
    }
    /// Over all steps.
    pub fn utilisation(&self) -> f64 {
        ratio(
            self.inner_active_lanes + self.leaf_active_lanes,
            (self.inner_steps + self.leaf_steps) * self.width as u64,
        )
    }
    /// The deterministic lockstep cost per ray: C_inn·inner steps + C_tri·leaf steps per packet,
    /// times packets, divided by rays (each step costs W lanes' work).
    pub fn step_cost_per_ray(&self, rays: usize, c_inn: f64, c_tri: f64) -> f64 {
        if rays == 0 {
            return 0.0;
        }
        (c_inn * self.inner_steps as f64 + c_tri * self.leaf_steps as f64) * self.width as f64 / rays as f64
    }
    fn add(&mut self, o: &SimdStats) {
        self.packets += o.packets;
        self.inner_steps += o.inner_steps;
        self.inner_active_lanes += o.inner_active_lanes;
        self.leaf_steps += o.leaf_steps;
        self.leaf_active_lanes += o.leaf_active_lanes;
    }
}

fn ratio(a: u64, b: u64) -> f64 {
    if b == 0 {
        0.0
    } else {
        a as f64 / b as f64
    }
}

/// The active lanes as a bit mask (W ≤ 64).
#[inline(always)]
fn lane_mask<const W: usize>(active: &[bool; W]) -> u64 {
    let mut m = 0u64;
    for (l, &a) in active.iter().enumerate() {
        m |= (a as u64) << l;
    }
    m
}

/// The lanes of a mask in increasing order.
#[inline(always)]
fn lanes_of_mask(mut m: u64) -> impl Iterator<Item = usize> {
    std::iter::from_fn(move || {
        if m == 0 {
            return None;
        }
        let l = m.trailing_zeros() as usize;
        m &= m - 1;
        Some(l)
    })
}

/// The active lanes in increasing order: the lane loops visit only them (no branch per lane).
#[inline(always)]
fn lanes_of<const W: usize>(active: &[bool; W]) -> impl Iterator<Item = usize> {
    lanes_of_mask(lane_mask(active))
}

const NONE: u8 = 0;
const INNER: u8 = 1;
const LEAF: u8 = 2;

/// The state of one packet's lanes.
struct Lanes<const W: usize> {
    pre: [RayPre; W],
    org: [[f32; W]; 3],
    inv: [[f32; W]; 3],
    inv_far: [[f32; W]; 3],
    neg: [[bool; W]; 3],
    t_min: [f32; W],
    best_t: [f32; W],
    best_id: [u32; W],
    kind: [u8; W],
    cur: [ChildRef; W],
    has_parked: [bool; W],
    parked_next: [u32; W],
    parked_left: [u32; W],
    sp: [usize; W],
    ctr: [RayCounters; W],
}

struct Packet<'a, const W: usize> {
    layout: &'a TraceLayout,
    lanes: Lanes<W>,
    stack: &'a mut [StackEntry],
    ss: usize,
    any: bool,
    count: bool,
    stats: SimdStats,
}

impl<'a, const W: usize> Packet<'a, W> {
    #[inline(always)]
    fn set_cur(&mut self, l: usize, r: ChildRef) {
        self.lanes.cur[l] = r;
        self.lanes.kind[l] = if r.is_leaf() { LEAF } else { INNER };
    }

    #[inline(always)]
    fn pop(&mut self, l: usize) {
        let ln = &mut self.lanes;
        while ln.sp[l] > 0 {
            ln.sp[l] -= 1;
            let e = self.stack[l * self.ss + ln.sp[l]];
            if e.t <= ln.best_t[l] * HIT_SLACK {
                self.set_cur(l, ChildRef { index: e.index, count: e.count });
                return;
            }
        }
        ln.kind[l] = NONE;
    }

    /// Parks the lane's current leaf (it must be one).
    #[inline(always)]
    fn park(&mut self, l: usize) {
        let ln = &mut self.lanes;
        ln.has_parked[l] = true;
        ln.parked_next[l] = ln.cur[l].index;
        ln.parked_left[l] = ln.cur[l].leaf_len();
        ln.kind[l] = NONE;
        if self.count {
            ln.ctr[l].leaves += 1;
        }
    }

    /// After a parked leaf is done (or when a lane holds an unparked leaf): pop if nothing is
    /// held, park a held leaf; stops with a parked non-empty leaf, an inner node, or nothing.
    #[inline(always)]
    fn advance_leaf(&mut self, l: usize) {
        loop {
            if self.lanes.has_parked[l] && self.lanes.parked_left[l] > 0 {
                return;
            }
            self.lanes.has_parked[l] = false;
            if self.lanes.kind[l] == NONE {
                self.pop(l);
            }
            if self.lanes.kind[l] == LEAF {
                self.park(l);
                continue;
            }
            return;
        }
    }

    #[inline(always)]
    fn finish(&mut self, l: usize) {
        self.lanes.kind[l] = NONE;
        self.lanes.has_parked[l] = false;
        self.lanes.parked_left[l] = 0;
        self.lanes.sp[l] = 0;
    }

    /// One inner step over all lanes; `active` lanes act on the result.
    #[inline(always)]
    fn inner_step(&mut self, active: &[bool; W], speculative: bool) {
        let nodes = &self.layout.nodes[..];
        // Gather the 12 planes, sign-selected: near[a][c][l], far[a][c][l].
        let mut near = [[[0.0f32; W]; 2]; 3];
        let mut far = [[[0.0f32; W]; 2]; 3];
        for l in 0..W {
            let idx = if active[l] { self.lanes.cur[l].index as usize } else { 0 };
            let n = &nodes[idx];
            for a in 0..3 {
                let s = self.lanes.neg[a][l] as usize;
                for c in 0..2 {
                    near[a][c][l] = n.planes[a][s][c];
                    far[a][c][l] = n.planes[a][s ^ 1][c];
                }
            }
        }
        let mut t_enter = [[0.0f32; W]; 2];
        let mut hit = [[false; W]; 2];
        for c in 0..2 {
            let mut tn = self.lanes.t_min;
            let mut tf = [f32::INFINITY; W];
            for a in 0..3 {
                for l in 0..W {
                    let o = self.lanes.org[a][l];
                    tn[l] = fmax((near[a][c][l] - o) * self.lanes.inv[a][l], tn[l]);
                    tf[l] = fmin((far[a][c][l] - o) * self.lanes.inv_far[a][l], tf[l]);
                }
            }
            for l in 0..W {
                let f = fmin(tf[l], self.lanes.best_t[l] * HIT_SLACK);
                hit[c][l] = tn[l] <= f;
                t_enter[c][l] = tn[l];
            }
        }
        // The lanes' decisions, in three passes over the active lanes (each lane does the
        // scalar kernel's steps in its order; lanes are independent): move, pop, park.
        let mut pops = 0u64;
        for l in lanes_of(active) {
            if self.count {
                self.lanes.ctr[l].inner += 1;
            }
            let node = &nodes[self.lanes.cur[l].index as usize];
            let (h0, h1) = (hit[0][l], hit[1][l]);
            // As in the scalar kernel: enter the nearer hit child (child 0 on a tie), push the
            // other when both are hit, with selects instead of a four-way branch. The slot is
            // written even when it is not pushed (it is free, and in range: a lane's stack
            // depth is at most its node's depth); a lane that hits neither child pops below.
            let both = h0 & h1;
            let first = (!h0 | (both & (t_enter[1][l] < t_enter[0][l]))) as usize;
            let second = first ^ 1;
            let sp = self.lanes.sp[l];
            self.stack[l * self.ss + sp] =
                StackEntry { index: node.child[second], count: node.count[second], t: t_enter[second][l] };
            self.lanes.sp[l] = sp + both as usize;
            self.set_cur(l, node.child_ref(first));
            pops |= ((!(h0 | h1)) as u64) << l;
        }
        for l in lanes_of_mask(pops) {
            self.pop(l);
        }
        if speculative {
            for l in lanes_of(active) {
                if self.lanes.kind[l] == LEAF && !self.lanes.has_parked[l] {
                    self.park(l);
                    self.pop(l);
                }
            }
        }
    }

    /// One leaf step: every lane with a parked leaf tests its next triangle.
    #[inline(always)]
    fn leaf_step(&mut self, active: &[bool; W]) {
        let tris = &self.layout.tris[..];
        // Gather the corners relative to the origin, in each lane's Woop axis order.
        let mut p = [[[0.0f32; W]; 3]; 3]; // p[corner][axis k][lane]
        for l in 0..W {
            let idx = if active[l] { self.lanes.parked_next[l] as usize } else { 0 };
            let t = &tris[idx];
            let pre = &self.lanes.pre[l];
            for (v, pv) in p.iter_mut().enumerate() {
                for (j, pj) in pv.iter_mut().enumerate() {
                    // min(2): a no-op (every k < 3) that drops the bounds check.
                    pj[l] = t.v[v][pre.k[j].min(2)] - pre.org_k[j];
                }
            }
        }
        let mut tt = [0.0f32; W];
        let mut ok = [false; W];
        let mut exact_zero = [false; W];
        for l in 0..W {
            let [sx, sy, sz] = self.lanes.pre[l].shear;
            let ax = p[0][0][l] - sx * p[0][2][l];
            let ay = p[0][1][l] - sy * p[0][2][l];
            let bx = p[1][0][l] - sx * p[1][2][l];
            let by = p[1][1][l] - sy * p[1][2][l];
            let cx = p[2][0][l] - sx * p[2][2][l];
            let cy = p[2][1][l] - sy * p[2][2][l];
            let u = cx * by - cy * bx;
            let v = ax * cy - ay * cx;
            let w = bx * ay - by * ax;
            exact_zero[l] = u == 0.0 || v == 0.0 || w == 0.0;
            let outside = (u < 0.0 || v < 0.0 || w < 0.0) && (u > 0.0 || v > 0.0 || w > 0.0);
            let det = u + v + w;
            let t_scaled = u * (sz * p[0][2][l]) + v * (sz * p[1][2][l]) + w * (sz * p[2][2][l]);
            ok[l] = !outside && det != 0.0;
            tt[l] = t_scaled / det;
        }
        for l in lanes_of(active) {
            let id_index = self.lanes.parked_next[l] as usize;
            let tri = &tris[id_index];
            if exact_zero[l] {
                // The rare f64 fallback: the scalar test does exactly the same arithmetic.
                match intersect(&self.lanes.pre[l], tri) {
                    Some(h) => {
                        ok[l] = true;
                        tt[l] = h.t;
                    }
                    None => ok[l] = false,
                }
            } else if ok[l] {
                // The hit distance as every kernel reports it.
                tt[l] = plane_distance(&self.lanes.pre[l], tri, tt[l]);
            }
            if self.count {
                self.lanes.ctr[l].tris += 1;
            }
            self.lanes.parked_next[l] += 1;
            self.lanes.parked_left[l] -= 1;
            let ln = &mut self.lanes;
            if ok[l] && closer(tt[l], tri.id, ln.t_min[l], ln.best_t[l], ln.best_id[l]) {
                ln.best_t[l] = tt[l];
                ln.best_id[l] = tri.id;
                if self.any {
                    self.finish(l);
                    continue;
                }
            }
            if self.lanes.parked_left[l] == 0 {
                self.advance_leaf(l);
            }
        }
    }

    #[inline(always)]
    fn run(&mut self, speculative: bool) {
        loop {
            // (a) inner phase
            loop {
                let mut active = [false; W];
                let mut n_active = 0u64;
                let mut all_parked = true;
                for l in 0..W {
                    active[l] = self.lanes.kind[l] == INNER && (speculative || !self.lanes.has_parked[l]);
                    n_active += active[l] as u64;
                    all_parked &= !active[l] || self.lanes.has_parked[l];
                }
                if n_active == 0 || (speculative && all_parked) {
                    break;
                }
                self.stats.inner_steps += 1;
                self.stats.inner_active_lanes += n_active;
                self.inner_step(&active, speculative);
            }
            // (b) leaf phase
            for l in 0..W {
                if self.lanes.kind[l] == LEAF && !self.lanes.has_parked[l] {
                    self.advance_leaf(l);
                }
            }
            loop {
                let mut active = [false; W];
                let mut n_active = 0u64;
                for l in 0..W {
                    active[l] = self.lanes.has_parked[l] && self.lanes.parked_left[l] > 0;
                    n_active += active[l] as u64;
                }
                if n_active == 0 {
                    break;
                }
                self.stats.leaf_steps += 1;
                self.stats.leaf_active_lanes += n_active;
                self.leaf_step(&active);
            }
            if (0..W).all(|l| self.lanes.kind[l] == NONE && !self.lanes.has_parked[l]) {
                return;
            }
        }
    }
}

/// Traces `rays` in packets of W consecutive rays.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn trace_packets<const W: usize>(
    layout: &TraceLayout,
    rays: &[Ray],
    any: bool,
    speculative: bool,
    count: bool,
    hits: &mut [Hit],
    counters: &mut [RayCounters],
) -> SimdStats {
    let ss = layout.stack_size();
    let mut stack = vec![StackEntry::default(); W * ss];
    let mut total = SimdStats { width: W, ..Default::default() };
    let dummy = RayPre::new(&Ray { org: [0.0; 3], dir: [1.0, 1.0, 1.0], t_min: 0.0, t_max: 0.0 });
    for (pi, chunk) in rays.chunks(W).enumerate() {
        let mut lanes = Lanes::<W> {
            pre: [dummy; W],
            org: [[0.0; W]; 3],
            inv: [[1.0; W]; 3],
            inv_far: [[1.0; W]; 3],
            neg: [[false; W]; 3],
            t_min: [0.0; W],
            best_t: [0.0; W],
            best_id: [Hit::NONE; W],
            kind: [NONE; W],
            cur: [ChildRef { index: 0, count: 0 }; W],
            has_parked: [false; W],
            parked_next: [0; W],
            parked_left: [0; W],
            sp: [0; W],
            ctr: [RayCounters::default(); W],
        };
        for (l, ray) in chunk.iter().enumerate() {
            let pre = RayPre::new(ray);
            lanes.pre[l] = pre;
            for a in 0..3 {
                lanes.org[a][l] = pre.org[a];
                lanes.inv[a][l] = pre.inv[a];
                lanes.inv_far[a][l] = pre.inv_far[a];
                lanes.neg[a][l] = pre.neg[a] == 1;
            }
            lanes.t_min[l] = ray.t_min;
            lanes.best_t[l] = ray.t_max;
            lanes.cur[l] = layout.root;
            lanes.kind[l] = if layout.root.is_leaf() { LEAF } else { INNER };
        }
        let mut p = Packet::<W> {
            layout,
            lanes,
            stack: &mut stack,
            ss,
            any,
            count,
            stats: SimdStats { width: W, packets: 1, ..Default::default() },
        };
        p.run(speculative);
        let base = pi * W;
        for l in 0..chunk.len() {
            hits[base + l] = Hit { t: p.lanes.best_t[l], tri: p.lanes.best_id[l] };
            if count {
                counters[base + l] = p.lanes.ctr[l];
            }
        }
        total.add(&p.stats);
    }
    total
}

type PacketFn = fn(&TraceLayout, &[Ray], bool, bool, bool, &mut [Hit], &mut [RayCounters]) -> SimdStats;

macro_rules! isa_entry {
    ($name:ident, $w:expr, $feat:literal) => {
        /// The lane loops compiled for one ISA and width.
        ///
        /// # Safety
        /// The CPU must have every feature in the `target_feature` list (checked by
        /// [`Isa::supported`]).
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = $feat)]
        unsafe fn $name(
            layout: &TraceLayout,
            rays: &[Ray],
            any: bool,
            spec: bool,
            count: bool,
            hits: &mut [Hit],
            ctr: &mut [RayCounters],
        ) -> SimdStats {
            trace_packets::<$w>(layout, rays, any, spec, count, hits, ctr)
        }
    };
}

isa_entry!(avx512_8, 8, "avx,avx2,fma,bmi1,bmi2,popcnt,avx512f,avx512bw,avx512vl");
isa_entry!(avx512_16, 16, "avx,avx2,fma,bmi1,bmi2,popcnt,avx512f,avx512bw,avx512vl");
isa_entry!(avx512_32, 32, "avx,avx2,fma,bmi1,bmi2,popcnt,avx512f,avx512bw,avx512vl");
isa_entry!(avx2_8, 8, "avx,avx2,fma,bmi1,bmi2,popcnt");
isa_entry!(avx2_16, 16, "avx,avx2,fma,bmi1,bmi2,popcnt");
isa_entry!(avx2_32, 32, "avx,avx2,fma,bmi1,bmi2,popcnt");

fn portable<const W: usize>(
    layout: &TraceLayout,
    rays: &[Ray],
    any: bool,
    spec: bool,
    count: bool,
    hits: &mut [Hit],
    ctr: &mut [RayCounters],
) -> SimdStats {
    trace_packets::<W>(layout, rays, any, spec, count, hits, ctr)
}

/// Runs `f` with the ISA's instantiation for `width`; `None` for an unsupported width or an
/// ISA this CPU lacks.
fn select(width: usize, isa: Isa) -> Option<PacketFn> {
    if !WIDTHS.contains(&width) || !Isa::available().contains(&isa) {
        return None;
    }
    #[cfg(target_arch = "x86_64")]
    {
        // SAFETY (in the closures): `Isa::available` checked the CPU features above.
        let f: PacketFn = match (isa, width) {
            (Isa::Avx512, 8) => |a, b, c, d, e, f, g| unsafe { avx512_8(a, b, c, d, e, f, g) },
            (Isa::Avx512, 16) => |a, b, c, d, e, f, g| unsafe { avx512_16(a, b, c, d, e, f, g) },
            (Isa::Avx512, _) => |a, b, c, d, e, f, g| unsafe { avx512_32(a, b, c, d, e, f, g) },
            (Isa::Avx2, 8) => |a, b, c, d, e, f, g| unsafe { avx2_8(a, b, c, d, e, f, g) },
            (Isa::Avx2, 16) => |a, b, c, d, e, f, g| unsafe { avx2_16(a, b, c, d, e, f, g) },
            (Isa::Avx2, _) => |a, b, c, d, e, f, g| unsafe { avx2_32(a, b, c, d, e, f, g) },
            (Isa::Portable, 8) => portable::<8>,
            (Isa::Portable, 16) => portable::<16>,
            (Isa::Portable, _) => portable::<32>,
        };
        Some(f)
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        Some(match width {
            8 => portable::<8>,
            16 => portable::<16>,
            _ => portable::<32>,
        })
    }
}

/// Traces rays of one query with the given width (8, 16, 32), variant and ISA. Panics on an
/// unsupported width or an ISA the CPU lacks (check [`Isa::available`] and [`WIDTHS`]).
pub fn trace_simd_with(
    layout: &TraceLayout,
    rays: &[Ray],
    query: Query,
    width: usize,
    variant: SimdVariant,
    isa: Isa,
    counters: bool,
) -> (TraceResult, SimdStats) {
    let f = select(width, isa).unwrap_or_else(|| panic!("SIMD width {width} with {isa:?} is not available"));
    let mut hits = vec![Hit { t: 0.0, tri: Hit::NONE }; rays.len()];
    let mut ctr = if counters { vec![RayCounters::default(); rays.len()] } else { Vec::new() };
    let stats =
        f(layout, rays, query == Query::Any, variant == SimdVariant::Speculative, counters, &mut hits, &mut ctr);
    (TraceResult { hits, counters: counters.then_some(ctr) }, stats)
}

/// Traces a ray set with the best ISA, with counters.
pub fn trace_simd(layout: &TraceLayout, rays: &RaySet, width: usize, variant: SimdVariant) -> (TraceResult, SimdStats) {
    trace_simd_with(layout, &rays.rays, rays.query(), width, variant, Isa::best(), true)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The feature lists that runtime detection checks are exactly the lists the compiled
    /// paths enable (read from the `#[target_feature]` attributes in the sources), so no path
    /// can run on a CPU that lacks one of its instructions.
    #[test]
    fn detection_checks_every_feature_a_path_enables() {
        let sorted = |v: Vec<&str>| {
            let mut v: Vec<String> = v.into_iter().map(str::to_string).collect();
            v.sort();
            v
        };
        let lists = |src: &str, marker: &str| -> Vec<Vec<String>> {
            src.lines()
                .filter(|l| l.trim_start().starts_with(marker))
                .filter_map(|l| l.split('"').nth(1))
                .map(|feats| sorted(feats.split(',').collect()))
                .collect()
        };
        let simd = lists(include_str!("simd.rs"), "isa_entry!(avx");
        assert_eq!(simd.len(), 6, "six ISA entries");
        for (i, l) in simd.iter().enumerate() {
            let want = if i < 3 { AVX512_FEATURES } else { AVX2_FEATURES };
            assert_eq!(l, &sorted(want.to_vec()), "isa entry {i}");
        }
        for (file, src) in [("scalar.rs", include_str!("scalar.rs")), ("throughput.rs", include_str!("throughput.rs"))]
        {
            let l = lists(src, "#[target_feature(enable = \"avx,avx2");
            assert_eq!(l, vec![sorted(AVX2_FEATURES.to_vec())], "{file}: the AVX2 compilation");
        }
        assert!(!cpu_has_all(&["no-such-feature"]));
        assert!(Isa::Portable.supported());
        assert_eq!(Isa::available().contains(&Isa::Avx512), Isa::Avx512.supported());
    }
}

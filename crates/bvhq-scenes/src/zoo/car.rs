//! `car`: VEYRON / MUSTANG in Aila et al. (2013): a smooth closed body (a cube-sphere shaped
//! into a boxy superellipsoid: long low nose, cabin bump, tapered tail) with interior detail
//! hidden inside it, as in the paper's car models: two seats with cushions, a dashboard with
//! gauges, a steering wheel with spokes, pedals, a gear lever; and four wheels (tyre torus,
//! rim, spokes, hub, brake disc). Shares of the budget: body 40%, wheels 34%, interior 26%,
//! and a bumpy cabin carpet takes the rest. Views: three around the car and one from the
//! driver's seat.

use super::furniture::sides_within;
use super::mesh::{grid_cells, look_at, MeshBuilder};
use super::Built;
use bvhq_core::rng::Rng;
use glam::Vec3;

const LENGTH: f32 = 4.4;
const WIDTH: f32 = 1.9;

/// Roof line of the body (y of the top) at x in [-1, 1] along the length (+x is the front).
fn roof(x: f32) -> f32 {
    let cabin = (-(x + 0.1).powi(2) / 0.12).exp();
    0.95 + 0.42 * cabin - 0.1 * x.max(0.0)
}

fn body_point(p: Vec3, cabin_squash: f32) -> Vec3 {
    let d = p.normalize();
    // Superellipsoid: push the sphere towards the cube a little for flat flanks.
    let boxy = |c: f32| c.signum() * c.abs().powf(0.7);
    let (x, y, z) = (boxy(d.x), boxy(d.y), boxy(d.z));
    let taper = 1.0 - 0.18 * x * x;
    let (bottom, top) = (0.3, roof(x) - cabin_squash * (z * z));
    let mid = 0.5 * (bottom + top);
    Vec3::new(0.5 * LENGTH * x, mid + 0.5 * (top - bottom) * y, 0.5 * WIDTH * z * taper)
}

/// One wheel at `center` with its axle along z: tyre, rim, `spokes`, hub, brake disc.
fn wheel(m: &mut MeshBuilder, center: Vec3, outward: f32, tyre: (usize, usize), spokes: usize, sides: usize) {
    let (r_out, r_tyre) = (0.34, 0.1);
    let axle = Vec3::Z * outward;
    m.torus(center, Vec3::Z, r_out - r_tyre, r_tyre, tyre.0, tyre.1);
    let rim_plane = center + axle * 0.05;
    m.cylinder(rim_plane - axle * 0.12, rim_plane, r_out - r_tyre - 0.01, tyre.0, false);
    m.cylinder(rim_plane - axle * 0.02, rim_plane + axle * 0.02, 0.07, sides, true);
    for k in 0..spokes {
        let a = k as f32 / spokes as f32 * std::f32::consts::TAU;
        let dir = Vec3::new(a.cos(), a.sin(), 0.0);
        m.cylinder(rim_plane + dir * 0.06, rim_plane + dir * (r_out - r_tyre - 0.02), 0.012, sides, false);
    }
    m.cylinder(center - axle * 0.08, center - axle * 0.04, 0.16, tyre.0, true);
}

pub(crate) fn build(detail: f64, seed: u64) -> Built {
    let mut rng = Rng::fork(seed, 0xCA);
    let mut m = MeshBuilder::with_capacity(detail as usize);
    let n = (detail * 0.40 / 12.0).sqrt().max(4.0) as usize;
    let squash = rng.range_f32(0.05, 0.2);
    m.cube_sphere(n, move |p| body_point(p, squash));

    // Wheels.
    let per_wheel = detail * 0.34 / 4.0;
    let spokes = 5 + rng.below(6) as usize;
    let sides = sides_within(per_wheel * 0.25 / (spokes as f64 + 1.0), 3, 64, |s| 2 * s + 4 * s - 4);
    let tyre = grid_cells(per_wheel * 0.6, 3.0, 1.0);
    for (x, z) in [(0.32, 1.0), (-0.3, 1.0), (0.32, -1.0), (-0.3, -1.0)] {
        let c = Vec3::new(x * LENGTH, 0.34, z * (0.5 * WIDTH - 0.12));
        wheel(&mut m, c, z, tyre, spokes, sides);
    }

    // Interior: seats, dashboard, steering wheel, pedals, gear lever.
    let cushion = grid_cells(detail * 0.26 / 8.0, 1.0, 1.0);
    for z in [-0.42f32, 0.42] {
        let base = Vec3::new(-0.45, 0.45, z);
        m.cuboid(base + Vec3::new(-0.25, -0.12, -0.25), base + Vec3::new(0.25, 0.0, 0.25));
        let (cu, cv) = cushion;
        // Seat cushion and back rest as bulging grids.
        m.grid(cu, cv, false, false, |u, v| {
            let bulge = 0.06 * (std::f32::consts::PI * u).sin() * (std::f32::consts::PI * v).sin();
            base + Vec3::new(0.25 - 0.5 * v, bulge, -0.25 + 0.5 * u)
        });
        m.grid(cu, cv, false, false, |u, v| {
            let bulge = 0.05 * (std::f32::consts::PI * u).sin() * (std::f32::consts::PI * v).sin();
            base + Vec3::new(-0.25 - 0.1 * v + bulge, 0.6 * v, -0.25 + 0.5 * u)
        });
    }
    let dash = Vec3::new(0.35, 0.85, 0.0);
    m.cuboid(dash + Vec3::new(-0.12, -0.15, -0.8), dash + Vec3::new(0.12, 0.05, 0.8));
    let (du, dv) = grid_cells(detail * 0.26 / 4.0, 3.0, 1.0);
    m.grid(du, dv, false, false, |u, v| {
        dash + Vec3::new(-0.12 - 0.05 * (std::f32::consts::PI * u).sin() * v, 0.05 + 0.04 * v, 0.8 - 1.6 * u)
    });
    let wheel_c = Vec3::new(0.05, 0.85, -0.42);
    let ring = grid_cells(detail * 0.26 / 8.0, 4.0, 1.0);
    m.torus(wheel_c, Vec3::new(1.0, 0.4, 0.0), 0.18, 0.015, ring.0, ring.1);
    for k in 0..3 {
        let a = k as f32 / 3.0 * std::f32::consts::TAU;
        let axis = Vec3::new(1.0, 0.4, 0.0).normalize();
        let u = axis.any_orthonormal_vector();
        let dir = u * a.cos() + axis.cross(u) * a.sin();
        m.cylinder(wheel_c, wheel_c + dir * 0.17, 0.01, sides, false);
    }
    m.cylinder(wheel_c, dash + Vec3::new(0.0, -0.05, -0.42), 0.02, sides, true);
    for k in 0..3 {
        let p = Vec3::new(0.9, 0.35, -0.55 + 0.12 * k as f32);
        m.cuboid(p - Vec3::new(0.02, 0.05, 0.04), p + Vec3::new(0.02, 0.05, 0.04));
    }
    m.cylinder(Vec3::new(0.1, 0.4, 0.0), Vec3::new(0.05, 0.62, 0.0), 0.012, sides, true);
    m.sphere(Vec3::new(0.05, 0.64, 0.0), 0.03, 2 * sides, sides);

    // The cabin carpet, a bumpy grid on the floor pan, takes what is left of the budget.
    let (cx, cz) = grid_cells((detail - m.triangle_count() as f64).max(2.0), 1.6, 1.5);
    m.grid(cx, cz, false, false, |u, v| {
        let bump = 0.01 * ((u * 40.0).sin() * (v * 37.0).sin());
        Vec3::new(0.8 - 1.6 * v, 0.33 + bump, -0.75 + 1.5 * u)
    });

    let bounds_views = {
        let mut b = bvhq_core::Aabb::EMPTY;
        for p in &m.positions {
            b.grow(*p);
        }
        bvhq_core::Viewpoint::around_bounds(&b, Vec3::Y)
    };
    let mut views = bounds_views;
    views.push(look_at(
        "inside_driver",
        Vec3::new(-0.4, 1.02, -0.42),
        wheel_c + Vec3::new(0.2, 0.0, 0.0),
        Vec3::Y,
        70.0,
    ));
    Built { mesh: m, views }
}

//! Scratch: occlusion debug.
use imsl_sim::truth::visible_fraction;
use imsl_sim::world::Scene;
use imsl_sim::{World, render_frame};
fn main() {
    let world = World::from_arg("room").unwrap();
    let Scene::Room { balls } = world.scene() else { return };
    let theta: f64 = std::env::args().nth(1).unwrap().parse().unwrap();
    let pose = world.camera_pose(theta);
    let (h, payload) = render_frame(&world, theta, 0, 0);
    let frame = imsl_common::msg::FrameRef::new(&h, &payload);
    for (i, b) in balls.iter().enumerate() {
        let c = pose.to_camera(&b.position);
        let uv = world.camera().project(&c);
        println!("ball {i} c {c:?} uv {uv:?} r_px {:.1} frac {:.3}", world.camera().fx * b.radius / c.z, visible_fraction(balls, i, &pose.origin()));
    }
    let far = balls[1];
    let c = pose.to_camera(&far.position);
    let (lo, hi) = ((c.z - far.radius) * 1000.0, c.z * 1000.0 + 1.0);
    for j in 105..135 {
        let row: String = (200..250).map(|i| {
            let z = f64::from(frame.depth_raw(i, j));
            if z >= lo && z <= hi { 'F' } else if z < 1000.0 { 'N' } else { '.' }
        }).collect();
        println!("{j:3} {row}");
    }
}

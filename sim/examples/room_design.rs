//! Scratch: prints a room world's aspects, segments and per-bin geometry.
use imsl_sim::truth::visible_fraction;
use imsl_sim::world::Scene;
use imsl_sim::{Truth, World};

fn main() {
    let arg = std::env::args().nth(1).unwrap_or("room".into());
    let world = World::from_arg(&arg).unwrap_or_else(|e| panic!("{e}"));
    let truth = Truth::new(&world);
    println!("aspects:");
    for (i, a) in truth.aspects().iter().enumerate() {
        println!("  s{i}: {}", a.label);
    }
    println!("segments:");
    for g in truth.segments() {
        println!("  {:+.4} .. {:+.4}  s{}  ({:.3} wide)", g.lo, g.hi, g.aspect, g.hi - g.lo);
    }
    let Scene::Room { balls } = world.scene() else { return };
    let m = world.camera();
    let sigma = world.actuator().noise_std;
    println!("bins (sigma {sigma}):");
    for (a, &th) in world.actions().iter().enumerate() {
        let pose = world.camera_pose(th);
        let s = truth.aspect_of(th).unwrap();
        let near = truth
            .segments()
            .iter()
            .flat_map(|g| [g.lo, g.hi])
            .filter(|b| *b > -0.9 + 1e-9 && *b < 0.3 - 1e-9)
            .map(|b| b - th)
            .min_by(|x, y| x.abs().total_cmp(&y.abs()))
            .unwrap();
        let row = truth.move_distribution(a);
        let row: Vec<String> = row.iter().map(|p| format!("{p:.3}")).collect();
        print!("  a{a} {th:+.1}: s{s} nearest boundary {near:+.4} ({:.1} sigma) p {}\n     ", near.abs() / sigma.max(1e-9), row.join(" "));
        for (i, b) in balls.iter().enumerate() {
            let c = pose.to_camera(&b.position);
            let f = visible_fraction(balls, i, &pose.origin());
            match m.project(&c) {
                Some(uv) if c.z > 0.0 => print!(" b{i}:({:.0},{:.0} r{:.1} d{:.2} v{:.2})", uv.x, uv.y, m.fx * b.radius / c.z, c.norm(), f),
                _ => print!(" b{i}:-"),
            }
        }
        println!();
    }
    // Pairwise distances.
    print!("pair distances:");
    for i in 0..balls.len() {
        for j in i + 1..balls.len() {
            print!(" {i}-{j}:{:.3}", (balls[i].position - balls[j].position).norm());
        }
    }
    println!();
}

//! 3D geometry for the simulator on nalgebra: vectors, rotations about the vertical axis, the
//! pinhole camera model (projection and back-projection) and camera poses as rigid transforms.
//!
//! World frame: x forward at pan 0, y to the left, z up (metres), the robotics convention, so a
//! positive pan or turntable angle turns counter-clockwise seen from above. Camera (optical)
//! frame: x right, y down, z forward; depth is z.
//!
//! Every function here performs the floating-point operations of the hand-written vector code
//! it replaced, in the same order (nalgebra's fixed-size dot products, cross products and
//! matrix-vector products sum their terms left to right), so rendered frames and the ground
//! truth are bit-identical to it.

use nalgebra::{IsometryMatrix3, Point2, Point3, Rotation3, Translation3, Vector3};

/// A 3D vector or point (metres).
pub type Vec3 = Vector3<f64>;

/// The rotation by `angle` radians about the world z axis (counter-clockwise seen from above).
pub fn rotation_z(angle: f64) -> Rotation3<f64> {
    Rotation3::from_axis_angle(&Vector3::z_axis(), angle)
}

/// `v` rotated by `angle` radians about the world z axis.
pub fn rotate_z(v: &Vec3, angle: f64) -> Vec3 {
    rotation_z(angle) * v
}

/// `v` scaled to unit length by its reciprocal norm (unchanged if it is zero).
pub fn unit_or_zero(v: &Vec3) -> Vec3 {
    let n = v.norm();
    if n > 0.0 { v * (1.0 / n) } else { *v }
}

/// Pinhole intrinsics of the simulated camera (pixels). Pixel `(i, j)` has its centre at
/// `u = i`, `v = j`, so `cx = (width - 1) / 2` is the image centre.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraModel {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl CameraModel {
    /// Image point `(u, v)` of a point in the camera frame, or `None` if it is not in front of
    /// the camera (`z <= 0`).
    pub fn project(&self, p: &Vec3) -> Option<Point2<f64>> {
        if p.z <= 0.0 {
            return None;
        }
        Some(Point2::new(
            self.cx + self.fx * p.x / p.z,
            self.cy + self.fy * p.y / p.z,
        ))
    }

    /// The camera-frame ray through image point `(u, v)`, scaled to depth 1:
    /// `((u - cx) / fx, (v - cy) / fy, 1)`, so a point at depth `z` on it is `z` times it.
    pub fn back_project(&self, u: f64, v: f64) -> Vec3 {
        Vec3::new((u - self.cx) / self.fx, (v - self.cy) / self.fy, 1.0)
    }

    /// Whether image point `(u, v)` lies at least `border` pixels inside every image edge
    /// (the edges being the centres of the first and last pixel rows and columns).
    pub fn inside(&self, u: f64, v: f64, border: f64) -> bool {
        u >= border
            && u <= f64::from(self.width) - 1.0 - border
            && v >= border
            && v <= f64::from(self.height) - 1.0 - border
    }
}

/// A camera pose: the rigid transform from the camera (optical) frame to the world frame. Its
/// rotation's columns are the world directions of the camera axes; its translation is the
/// optical centre.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraPose {
    /// Camera frame to world frame.
    pub camera_to_world: IsometryMatrix3<f64>,
}

impl CameraPose {
    /// A camera at `origin` heading `yaw` radians (counter-clockwise from the world x axis) and
    /// tilted down by `tilt` radians, with no roll: the rotation `Rz(yaw) Ry(tilt)` applied to
    /// the optical axes of a level camera looking along x (right = -y, down = -z, forward = x).
    ///
    /// Forward and right are the closed form of that product; down is `forward x right`, as the
    /// renderer has always computed it (it differs from the product in the last bit of some
    /// components, and keeping it keeps every frame bit-identical).
    pub fn yaw_tilt(origin: Vec3, yaw: f64, tilt: f64) -> Self {
        let (sy, cy) = yaw.sin_cos();
        let (st, ct) = tilt.sin_cos();
        let forward = Vec3::new(ct * cy, ct * sy, -st);
        let right = Vec3::new(sy, -cy, 0.0);
        let down = forward.cross(&right);
        let rotation = Rotation3::from_basis_unchecked(&[right, down, forward]);
        CameraPose {
            camera_to_world: IsometryMatrix3::from_parts(Translation3::from(origin), rotation),
        }
    }

    /// Optical centre in the world frame.
    pub fn origin(&self) -> Vec3 {
        self.camera_to_world.translation.vector
    }

    /// World direction of the camera's x axis (image right).
    pub fn right(&self) -> Vec3 {
        self.axis(0)
    }

    /// World direction of the camera's y axis (image down).
    pub fn down(&self) -> Vec3 {
        self.axis(1)
    }

    /// World direction of the optical axis.
    pub fn forward(&self) -> Vec3 {
        self.axis(2)
    }

    fn axis(&self, i: usize) -> Vec3 {
        self.camera_to_world
            .rotation
            .matrix()
            .column(i)
            .into_owned()
    }

    /// A world point in the camera frame.
    pub fn to_camera(&self, p: &Vec3) -> Vec3 {
        self.camera_to_world
            .inverse_transform_point(&Point3::from(*p))
            .coords
    }

    /// The world direction of camera-frame vector `v`.
    pub fn to_world_dir(&self, v: &Vec3) -> Vec3 {
        self.camera_to_world.transform_vector(v)
    }

    /// The image point of world point `p` under `model`, or `None` behind the camera.
    pub fn project(&self, model: &CameraModel, p: &Vec3) -> Option<Point2<f64>> {
        model.project(&self.to_camera(p))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: Vec3, b: Vec3) -> bool {
        (a - b).norm() < 1e-12
    }

    /// The former hand-written vector code, kept as the oracle of the bit-identity tests.
    mod hand {
        pub fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
            a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
        }
        pub fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
            [
                a[1] * b[2] - a[2] * b[1],
                a[2] * b[0] - a[0] * b[2],
                a[0] * b[1] - a[1] * b[0],
            ]
        }
        pub fn rotate_z(v: [f64; 3], angle: f64) -> [f64; 3] {
            let (s, c) = angle.sin_cos();
            [c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]]
        }
        /// Forward, right, down of a yaw/tilt pose.
        pub fn axes(yaw: f64, tilt: f64) -> [[f64; 3]; 3] {
            let (sy, cy) = yaw.sin_cos();
            let (st, ct) = tilt.sin_cos();
            let forward = [ct * cy, ct * sy, -st];
            let right = [sy, -cy, 0.0];
            [forward, right, cross(forward, right)]
        }
    }

    fn bits(v: &Vec3) -> [u64; 3] {
        [v.x.to_bits(), v.y.to_bits(), v.z.to_bits()]
    }

    fn arr(v: &Vec3) -> [f64; 3] {
        [v.x, v.y, v.z]
    }

    #[test]
    fn camera_axes_are_right_handed_and_orthonormal() {
        for &(yaw, tilt) in &[(0.0, 0.0), (0.7, 0.3), (-2.0, -0.4)] {
            let p = CameraPose::yaw_tilt(Vec3::zeros(), yaw, tilt);
            assert!((p.right().norm() - 1.0).abs() < 1e-12);
            assert!((p.down().norm() - 1.0).abs() < 1e-12);
            assert!((p.forward().norm() - 1.0).abs() < 1e-12);
            assert!(p.right().dot(&p.down()).abs() < 1e-12);
            assert!(close(p.right().cross(&p.down()), p.forward()));
            // The closed form is the product Rz(yaw) Ry(tilt) of the level camera's axes.
            let level = Rotation3::from_basis_unchecked(&[
                Vec3::new(0.0, -1.0, 0.0),
                Vec3::new(0.0, 0.0, -1.0),
                Vec3::new(1.0, 0.0, 0.0),
            ]);
            let product = rotation_z(yaw) * Rotation3::from_axis_angle(&Vec3::y_axis(), tilt);
            let want = product * level;
            let got = p.camera_to_world.rotation;
            assert!((want.matrix() - got.matrix()).norm() < 1e-15);
        }
        let p = CameraPose::yaw_tilt(Vec3::zeros(), 0.0, 0.0);
        assert!(close(p.down(), Vec3::new(0.0, 0.0, -1.0)));
        assert!(close(p.right(), Vec3::new(0.0, -1.0, 0.0)));
    }

    #[test]
    fn positive_yaw_turns_left_and_tilt_looks_down() {
        let cam = CameraModel {
            width: 640,
            height: 480,
            fx: 500.0,
            fy: 500.0,
            cx: 319.5,
            cy: 239.5,
        };
        // A point straight ahead and a little to the left (positive y).
        let target = Vec3::new(3.0, 0.5, 0.0);
        let pose = CameraPose::yaw_tilt(Vec3::zeros(), 0.0, 0.0);
        let uv = pose.project(&cam, &target).unwrap();
        assert!(uv.x < 319.5);
        let turned = CameraPose::yaw_tilt(Vec3::zeros(), 0.5f64.atan2(3.0), 0.0);
        let uv = pose_project(&turned, &cam, &target);
        assert!((uv.x - 319.5).abs() < 1e-9 && (uv.y - 239.5).abs() < 1e-9);
        let down = CameraPose::yaw_tilt(Vec3::zeros(), 0.0, 0.2);
        let uv = pose_project(&down, &cam, &Vec3::new(3.0, 0.0, 0.0));
        assert!(
            uv.y < 239.5,
            "a point at camera height appears above centre when tilted down"
        );
        // Back-projection inverts projection: the ray through a pixel, scaled to the depth.
        let c = Vec3::new(0.4, -0.3, 2.5);
        let uv = cam.project(&c).unwrap();
        let back = cam.back_project(uv.x, uv.y) * c.z;
        assert!(close(back, c), "{back:?}");
        // A world direction and back.
        let d = down.to_world_dir(&Vec3::new(0.0, 0.0, 1.0));
        assert!(close(d, down.forward()));
        assert!(cam.project(&Vec3::new(0.0, 0.0, -1.0)).is_none());
    }

    fn pose_project(pose: &CameraPose, cam: &CameraModel, p: &Vec3) -> Point2<f64> {
        pose.project(cam, p).unwrap()
    }

    /// nalgebra's products give exactly the bits of the hand-written code they replaced.
    #[test]
    fn nalgebra_operations_are_bit_identical_to_the_hand_written_ones() {
        let mut x = 0.123_456_789f64;
        let mut next = || {
            // A deterministic spread of magnitudes and signs.
            x = (x * 997.0 + 0.271_828_182).fract();
            (x - 0.5) * 10f64.powi((x * 6.0) as i32 - 3)
        };
        for _ in 0..2000 {
            let a = Vec3::new(next(), next(), next());
            let b = Vec3::new(next(), next(), next());
            let angle = next() * 7.0;
            assert_eq!(a.dot(&b).to_bits(), hand::dot(arr(&a), arr(&b)).to_bits());
            assert_eq!(
                bits(&a.cross(&b)),
                bits(&Vec3::from(hand::cross(arr(&a), arr(&b))))
            );
            let r = rotate_z(&a, angle);
            let h = hand::rotate_z(arr(&a), angle);
            for i in 0..3 {
                // Equal values; a zero may differ in sign only.
                assert!(r[i] == h[i], "{r:?} vs {h:?}");
            }
            assert_eq!(
                a.norm().to_bits(),
                hand::dot(arr(&a), arr(&a)).sqrt().to_bits()
            );
            let yaw = next();
            let tilt = next().clamp(-1.5, 1.5);
            let pose = CameraPose::yaw_tilt(a, yaw, tilt);
            let [forward, right, down] = hand::axes(yaw, tilt);
            let rel = [b.x - a.x, b.y - a.y, b.z - a.z];
            let want = Vec3::new(
                hand::dot(rel, right),
                hand::dot(rel, down),
                hand::dot(rel, forward),
            );
            assert_eq!(bits(&pose.to_camera(&b)), bits(&want));
            assert_eq!(bits(&pose.down()), bits(&Vec3::from(down)));
        }
    }
}

use super::*;
use crate::MarkerConfig;
use crate::synthetic::RoomScene;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn ray_cast(world_from_camera: &Isometry3<f64>, k: &Matrix3<f64>, px: Point2d) -> Point3<f64> {
    let dir_c = Vector3::new(
        (px.x - k[(0, 2)]) / k[(0, 0)],
        (px.y - k[(1, 2)]) / k[(1, 1)],
        1.0,
    );
    let dir = world_from_camera.rotation * dir_c;
    let o = world_from_camera.translation.vector;
    let mut best = f64::INFINITY;
    for (axis, value) in [(2usize, 0.0), (0, 4.0), (0, -4.0), (1, 4.0), (1, -4.0)] {
        if dir[axis].abs() < 1e-12 {
            continue;
        }
        let t = (value - o[axis]) / dir[axis];
        if t > 0.0 && t < best {
            best = t;
        }
    }
    Point3::from(o + dir * best)
}

/// Matched ORB keypoints of two RoomScene views agree with the scene's
/// own geometry (ray cast onto the floor and walls): no bias, so the
/// VO drift figures measure VO, not the renderer.
#[test]
fn matched_keypoints_agree_with_ray_cast_geometry() {
    let camera = CameraModel::BEBOP2_STREAM;
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let scene = RoomScene::new(&MarkerConfig::default(), 8.0, 3.0, 0.004, &mut rng).unwrap();
    let mut vo = VisualOdometry::new(VoConfig::default(), camera).unwrap();
    let a = super::tests::path_pose(0.5);
    let b = super::tests::path_pose(0.75);
    for (blur, noise) in [(0.0, 0.0), (0.8, 3.0)] {
        let ia = scene.render(&camera, &a, blur, noise, &mut rng).unwrap();
        let ib = scene.render(&camera, &b, blur, noise, &mut rng).unwrap();
        let fa = vo.detect(&ia, &Mat::default()).unwrap();
        let fb = vo.detect(&ib, &Mat::default()).unwrap();
        let matches = vo
            .match_descriptors(&fb.descriptors, &fa.descriptors)
            .unwrap();
        let k = vo.k;
        let mut sum = (0.0, 0.0);
        let mut n = 0.0;
        let mut sq = 0.0;
        for &(q, t) in &matches {
            let p = ray_cast(&a, &k, fa.points_px[t]);
            let pc = b.inverse() * p;
            let u = k[(0, 0)] * pc.x / pc.z + k[(0, 2)];
            let v = k[(1, 1)] * pc.y / pc.z + k[(1, 2)];
            let (dx, dy) = (fb.points_px[q].x - u, fb.points_px[q].y - v);
            if dx.abs() < 5.0 && dy.abs() < 5.0 {
                sum.0 += dx;
                sum.1 += dy;
                n += 1.0;
                sq += dx * dx + dy * dy;
            }
        }
        let (mean_x, mean_y, rms) = (sum.0 / n, sum.1 / n, (sq / n).sqrt());
        eprintln!(
            "blur {blur}: {} matches, {n} within 5 px, mean ({mean_x:.3}, {mean_y:.3}) px, rms {rms:.3} px",
            matches.len()
        );
        assert!(n > 200.0, "{n}");
        assert!(
            mean_x.abs() < 0.1 && mean_y.abs() < 0.1,
            "{mean_x} {mean_y}"
        );
        assert!(rms < 1.5, "{rms}");
    }
}

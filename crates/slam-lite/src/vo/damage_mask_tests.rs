use super::*;
use crate::MarkerConfig;
use crate::synthetic::RoomScene;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// No feature comes from a damaged macroblock, the last row and column
/// of the map standing for all beyond; a whole picture is unmasked.
#[test]
fn features_avoid_damaged_macroblocks() {
    let camera = CameraModel::BEBOP2_STREAM;
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let scene = RoomScene::new(&MarkerConfig::default(), 8.0, 3.0, 0.004, &mut rng).unwrap();
    let image = scene
        .render(&camera, &super::tests::path_pose(0.5), 0.0, 0.0, &mut rng)
        .unwrap();
    let mut vo = VisualOdometry::new(VoConfig::default(), camera).unwrap();
    let whole = vo.detect_frame(&image).unwrap().0.points_px.len();
    // The left half (columns 0-26 of 54) and the bottom row (29).
    let mut damaged = DamagedMacroblocks::default();
    for row in 0..30 {
        for column in 0..27 {
            damaged.mark(row, column);
        }
    }
    for column in 0..54 {
        damaged.mark(29, column);
    }
    let DetectedFrame(features) = vo.detect_frame_damaged(&image, &damaged).unwrap();
    assert!(whole > 200 && !features.points_px.is_empty(), "{whole}");
    // Undistorted points move by a few pixels at most.
    for p in &features.points_px {
        assert!(p.x >= 27.0 * 16.0 - 4.0 && p.y < 29.0 * 16.0 + 4.0, "{p:?}");
    }
    // Folded: on a picture wider than the map, its last column (63)
    // stands for every column beyond.
    let mut edges = DamagedMacroblocks::default();
    for row in 0..32 {
        edges.mark(row, 63);
        edges.mark(row, 0);
    }
    let mask = damage_mask(core::Size::new(1100, 600), &edges).unwrap();
    assert_eq!(core::count_non_zero(&mask).unwrap(), (1008 - 16) * 600);
    assert!(
        damage_mask(core::Size::new(856, 480), &DamagedMacroblocks::default())
            .unwrap()
            .empty()
    );
}

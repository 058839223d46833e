use super::*;
use crate::people::DetectorGeometry;
use crate::{Observation, Search, SearchConfig, SearchStatus, StopReason};

/// Three people in a slanted row in front of the paper's box (the simulator's scene).
fn row() -> Vec<StandingPerson> {
    [([-1.4, 3.9], 1.75), ([0.1, 3.6], 1.62), ([1.5, 3.3], 1.70)]
        .map(|(floor_m, height_m)| StandingPerson {
            floor_m,
            radius_m: 0.22,
            height_m,
        })
        .to_vec()
}

fn context() -> CompositionContext {
    CompositionContext {
        reference: Reference::preset("thirds-row-3").unwrap(),
        intrinsics: Intrinsics::BEBOP2,
        score: ScoreConfig {
            expected_subjects: Some(3),
            ..ScoreConfig::default()
        },
    }
}

/// What a noise-free camera facing the group's centroid sees at `p`: D^c and the view.
fn look(people: &[StandingPerson], p: [f64; 3]) -> (f64, FrameView) {
    let n = people.len() as f64;
    let c = people.iter().fold([0.0, 0.0], |a, s| {
        [a[0] + s.floor_m[0] / n, a[1] + s.floor_m[1] / n]
    });
    let pose = CameraPose {
        position_world_m: p,
        yaw_rad: (c[1] - p[1]).atan2(c[0] - p[0]),
        tilt_rad: 0.0,
    };
    let k = Intrinsics::BEBOP2;
    let boxes = visible_boxes(people, &pose, &k, &DetectorGeometry::default());
    let pixel: Vec<PixelBox> = boxes.iter().map(|b| PixelBox::from(*b)).collect();
    let ctx = context();
    let image = ImageSize {
        width_px: 856.0,
        height_px: 480.0,
    };
    let dc = score_frame(&pixel, image, &ctx.reference, &ctx.score).map_or(12.0, |s| s.dc);
    (
        dc,
        FrameView {
            yaw_rad: pose.yaw_rad,
            tilt_rad: 0.0,
            boxes_px: boxes,
        },
    )
}

/// Flies a search to the end; returns (observations, outcome, search).
fn fly(mut search: Search, with_views: bool) -> (usize, crate::Outcome, Search) {
    let people = row();
    let mut t_s = 0.0;
    while let Some(p) = search.next_target() {
        let (dc, view) = look(&people, p);
        t_s += 4.0;
        search
            .observe(Observation {
                position_m: p,
                dc_frames: vec![dc],
                t_s,
                views: if with_views { vec![view] } else { Vec::new() },
            })
            .unwrap();
    }
    match *search.status() {
        SearchStatus::Done(o) => (search.history().len(), o, search),
        SearchStatus::Searching => unreachable!("the loop ends when the search does"),
    }
}

/// The best noise-free D^c on a fine grid of the box (the centroid heading).
fn optimum() -> f64 {
    SearchBox::paper()
        .grid([31, 16, 11])
        .into_iter()
        .map(|p| look(&row(), p).0)
        .fold(f64::INFINITY, f64::min)
}

#[test]
fn with_boxes_the_search_finds_the_optimum_in_fewer_observations_than_blind() {
    let best = optimum();
    let model = Search::with_context(SearchConfig::default(), Some(context()), 3).unwrap();
    let (n_model, o_model, search) = fly(model, true);
    let blind = Search::with_context(SearchConfig::default(), Some(context()), 3).unwrap();
    let (n_blind, o_blind, _) = fly(blind, false);
    let gap = |o: &crate::Outcome| (look(&row(), o.best_position_m).0 - best) / best;
    assert_eq!(o_model.reason, StopReason::Converged, "{o_model:?}");
    assert!(
        gap(&o_model) <= 0.02,
        "model gap {} ({o_model:?})",
        gap(&o_model)
    );
    assert!(
        // A negative gap beats the fine grid's best node: both found the optimum.
        n_model < n_blind && gap(&o_model) <= gap(&o_blind).max(0.0),
        "model: {n_model} observations, gap {}; blind: {n_blind}, gap {}",
        gap(&o_model),
        gap(&o_blind)
    );
    // The map it stood on: every person within 10 cm, and the prediction at the
    // recommendation within 5 % of the truth there.
    let subjects = search.subjects();
    assert_eq!(subjects.len(), 3);
    for (s, p) in subjects.iter().zip(row()) {
        let d = (s.person.floor_m[0] - p.floor_m[0]).hypot(s.person.floor_m[1] - p.floor_m[1]);
        assert!(d < 0.1, "{s:?}: {d} m off");
    }
    let truth = look(&row(), o_model.best_position_m).0;
    assert!(
        (o_model.best_dc - truth).abs() <= 0.05 * truth,
        "{o_model:?} vs {truth}"
    );
}

#[test]
fn the_same_seed_and_views_give_the_same_targets_bit_for_bit() {
    let run = || {
        let s = Search::with_context(SearchConfig::default(), Some(context()), 9).unwrap();
        let (n, o, s) = fly(s, true);
        (n, o, s.history().to_vec())
    };
    assert_eq!(run(), run());
}

#[test]
fn the_thread_count_does_not_change_a_single_bit() {
    let run = |threads: usize| {
        let mut config = SearchConfig::default();
        config.model.threads = threads;
        let s = Search::with_context(config, Some(context()), 9).unwrap();
        let (n, o, s) = fly(s, true);
        (n, o, s.history().to_vec(), s.map())
    };
    let one = run(1);
    assert_eq!(one, run(2));
    assert_eq!(one, run(5));
}

#[test]
fn without_views_the_search_is_the_black_box_one() {
    let a = fly(Search::new(SearchConfig::default(), 5).unwrap(), false);
    let b = fly(
        Search::with_context(SearchConfig::default(), Some(context()), 5).unwrap(),
        false,
    );
    assert_eq!(a.0, b.0);
    assert_eq!(a.1, b.1);
}

#[test]
fn bad_views_are_typed_errors_naming_the_field_and_change_nothing() {
    let mut search = Search::with_context(SearchConfig::default(), Some(context()), 1).unwrap();
    let p = search.next_target().unwrap();
    let (dc, view) = look(&row(), p);
    let observation = |views: Vec<FrameView>| Observation {
        position_m: p,
        dc_frames: vec![dc],
        t_s: 1.0,
        views,
    };
    let with_box = |b: [f64; 4]| FrameView {
        boxes_px: vec![b],
        ..view.clone()
    };
    let cases = [
        (
            with_box([300.0, 100.0, 200.0, 300.0]),
            "views[0].boxes_px[0]",
        ),
        (
            with_box([800.0, 100.0, 900.0, 300.0]),
            "views[0].boxes_px[0]",
        ),
        (
            with_box([f64::NAN, 100.0, 200.0, 300.0]),
            "views[0].boxes_px[0][0]",
        ),
        (
            FrameView {
                yaw_rad: f64::INFINITY,
                ..view.clone()
            },
            "views[0].yaw_rad",
        ),
        (
            FrameView {
                tilt_rad: 2.0,
                ..view.clone()
            },
            "views[0].tilt_rad",
        ),
        (
            FrameView {
                boxes_px: vec![[1.0, 1.0, 2.0, 2.0]; crate::MAX_BOXES + 1],
                ..view.clone()
            },
            "views[0].boxes_px",
        ),
    ];
    let before = format!("{search:?}");
    for (bad, field) in cases {
        let error = search.observe(observation(vec![bad])).unwrap_err();
        assert!(error.to_string().starts_with(field), "{error}");
        assert_eq!(format!("{search:?}"), before);
    }
    search.observe(observation(vec![view])).unwrap();
}

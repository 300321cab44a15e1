//! Properties every domain must have, checked over every instance of every suite.

use orla_envs::baseline::{returns, Baseline, Stats};
use orla_envs::{make, Domain, EnvSpec, Frame, GoldObject};

fn all_instances() -> Vec<EnvSpec> {
    let mut v: Vec<EnvSpec> = Domain::ALL
        .iter()
        .flat_map(|d| d.train_suite().into_iter().chain(d.test_suite()))
        .collect();
    v.sort();
    v.dedup();
    v
}

#[test]
fn suites_are_as_the_paper_states() {
    let names = |specs: Vec<EnvSpec>| specs.iter().map(|s| s.to_string()).collect::<Vec<_>>();
    assert_eq!(
        names(Domain::ColumnBalls.train_suite()),
        ["column-balls:balls=1", "column-balls:balls=2", "column-balls:balls=3"]
    );
    assert_eq!(
        names(Domain::ColumnBalls.test_suite()),
        [
            "column-balls:balls=4,columns=random",
            "column-balls:balls=5,columns=random"
        ]
    );
    assert_eq!(
        Domain::DiagonalBalls.train_suite(),
        Domain::ColumnBalls.train_suite(),
        "a dynamics transfer"
    );
    assert_eq!(
        names(Domain::DiagonalBalls.test_suite()),
        ["diagonal-balls:balls=4", "diagonal-balls:balls=5"]
    );
    assert_eq!(
        names(Domain::MultitypeBalls.train_suite()),
        [
            "multitype-balls:green=1",
            "multitype-balls:green=1,red=1",
            "multitype-balls:green=2,red=1"
        ]
    );
    assert_eq!(
        names(Domain::MultitypeBalls.test_suite()),
        ["multitype-balls:green=2,red=2", "multitype-balls:green=3,red=2"]
    );
    assert_eq!(names(Domain::Navigation.train_suite()), ["navigation:goal=near"]);
    assert_eq!(names(Domain::Navigation.test_suite()), ["navigation:goal=any"]);
    assert_eq!(names(Domain::Pizza.train_suite()), ["pizza:pizzas=1", "pizza:pizzas=2"]);
    assert_eq!(
        names(Domain::Pizza.test_suite()),
        ["pizza:pizzas=3", "pizza:pizzas=4", "pizza:pizzas=5"]
    );
    for d in Domain::ALL {
        for t in d.test_suite() {
            assert!(!d.train_suite().contains(&t), "{t} is in both suites");
        }
    }
}

#[test]
fn every_gold_object_is_drawn_where_it_is_listed() {
    for spec in all_instances() {
        let mut env = make(&spec).unwrap();
        let info = env.info();
        let mut frame = Frame::new(env.frame_size());
        let mut objects: Vec<GoldObject> = Vec::new();
        env.reset(7).unwrap();
        for step in 0..60 {
            objects.clear();
            env.objects(&mut objects);
            env.render(&mut frame);
            let size = env.frame_size();
            for (i, o) in objects.iter().enumerate() {
                let b = o.bbox;
                assert!(b.x0 >= 0.0 && b.y0 >= 0.0 && b.x1 <= size.width as f32 && b.y1 <= size.height as f32);
                assert!(b.x1 > b.x0 && b.y1 > b.y0, "{spec}: empty box");
                assert_eq!(o.center, b.center());
                // The centre pixel shows this object's sprite unless a later object covers it.
                let (cx, cy) = (o.center[0].floor() as u32, o.center[1].floor() as u32);
                let covered = objects[i + 1..].iter().any(|p| {
                    let q = p.bbox;
                    (cx as f32) >= q.x0 && (cx as f32) < q.x1 && (cy as f32) >= q.y0 && (cy as f32) < q.y1
                });
                if !covered {
                    assert_eq!(
                        frame.pixel(cx, cy),
                        info.sprites[o.type_id as usize].color,
                        "{spec} step {step}: object {i} ({}) not drawn at its centre",
                        info.type_names[o.type_id as usize]
                    );
                }
            }
            // Nothing but sprites: every pixel outside all boxes is background.
            for y in 0..size.height {
                for x in 0..size.width {
                    let inside = objects.iter().any(|o| {
                        let b = o.bbox;
                        (x as f32) >= b.x0 && (x as f32) < b.x1 && (y as f32) >= b.y0 && (y as f32) < b.y1
                    });
                    if !inside {
                        assert_eq!(frame.pixel(x, y), info.background, "{spec}: stray pixel at {x},{y}");
                    }
                }
            }
            if env.step(step % env.num_actions()).unwrap().done() {
                env.reset(step as u64).unwrap();
            }
        }
    }
}

#[test]
fn episodes_are_a_function_of_the_seed() {
    for spec in all_instances() {
        let trace = |seed: u64| {
            let mut env = make(&spec).unwrap();
            env.reset(seed).unwrap();
            let mut out = Vec::new();
            for i in 0..200usize {
                let mut objects = Vec::new();
                env.objects(&mut objects);
                let s = env.step((i * 7 + i / 3) % env.num_actions()).unwrap();
                out.push((format!("{objects:?}"), s.reward.to_bits(), s.done()));
                if s.done() {
                    break;
                }
            }
            out
        };
        assert_eq!(trace(3), trace(3), "{spec}: same seed, same episode");
        assert_ne!(trace(3), trace(4), "{spec}: another seed, another episode");
    }
}

#[test]
fn oracle_beats_random_everywhere_and_tests_are_harder_for_the_oracle() {
    let mut oracle_mean = std::collections::HashMap::new();
    for spec in all_instances() {
        let mut env = make(&spec).unwrap();
        let o = Stats::of(&returns(env.as_mut(), Baseline::Oracle, 10, 100).unwrap());
        let r = Stats::of(&returns(env.as_mut(), Baseline::Random, 10, 100).unwrap());
        assert!(
            o.mean > r.mean + 2.0 * (o.sem + r.sem),
            "{spec}: oracle {o:?} vs random {r:?}"
        );
        oracle_mean.insert(spec.to_string(), o.mean);
    }
    // More balls make the oracle's job harder: its return drops from train to test.
    let m = |s: &str| oracle_mean[s];
    assert!(m("column-balls:balls=5,columns=random") < m("column-balls:balls=1"));
    assert!(m("diagonal-balls:balls=5") < m("column-balls:balls=1"));
}

#[test]
fn frame_size_is_configurable_and_scales_the_objects() {
    let mut small = orla_envs::make_str("column-balls:balls=2").unwrap();
    let mut big = orla_envs::make_str("column-balls:balls=2,width=96,height=96").unwrap();
    small.reset(5).unwrap();
    big.reset(5).unwrap();
    let (mut a, mut b) = (Vec::new(), Vec::new());
    small.objects(&mut a);
    big.objects(&mut b);
    assert_eq!(big.render_new().data().len(), 96 * 96 * 3);
    for (s, l) in a.iter().zip(&b) {
        assert!((l.center[0] - 2.0 * s.center[0]).abs() <= 1.0 && (l.center[1] - 2.0 * s.center[1]).abs() <= 1.0);
    }
}

//! The take forming while it generates: the editor's worker streams every step's x̂0 as
//! a motion of the whole take, on the shipped weights, and watching changes nothing of
//! the result (the same bytes as a generation nobody watched).

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use moco::app::worker::{Worker, WorkerEvent};
use moco::moco::inpaint::Inpaint;
use moco::moco::sampler::{generate, generate_inpainted, Models};
use moco::moco::scene::{Scene, SceneCondition};
use moco::motion::Motion;

fn shipped() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("models")
}

fn scene() -> Scene {
    let mut s = Scene::new(4.0);
    s.steps = 6;
    s.seed = 5;
    s.conditions = vec![
        SceneCondition::text("a person walks forward", 0.0, 2.5),
        SceneCondition::text("a person waves the right hand", 2.5, 4.0),
    ];
    s
}

/// Runs the worker's job to its end; returns the end and every distinct preview seen.
fn run(w: &mut Worker) -> (WorkerEvent, Vec<std::sync::Arc<Motion>>) {
    let start = Instant::now();
    let mut seen: Vec<std::sync::Arc<Motion>> = Vec::new();
    loop {
        assert!(start.elapsed() < Duration::from_secs(300), "the worker did not finish");
        std::thread::sleep(Duration::from_millis(2));
        let end = w.poll();
        if let Some(p) = w.preview() {
            if seen.last().is_none_or(|l| !std::sync::Arc::ptr_eq(l, &p)) {
                seen.push(p);
            }
        }
        if let Some(e) = end {
            return (e, seen);
        }
    }
}

fn same_bits(a: &Motion, b: &Motion) -> bool {
    a.frame_count() == b.frame_count()
        && a.local_rotations
            .iter()
            .zip(&b.local_rotations)
            .all(|(x, y)| x.to_array().map(f32::to_bits) == y.to_array().map(f32::to_bits))
        && a.root_translation
            .iter()
            .zip(&b.root_translation)
            .all(|(x, y)| x.to_array().map(f32::to_bits) == y.to_array().map(f32::to_bits))
        && a.expressions
            .iter()
            .map(|x| x.to_bits())
            .eq(b.expressions.iter().map(|x| x.to_bits()))
}

#[test]
fn the_worker_streams_every_step_and_the_take_is_the_unwatched_one() {
    let s = scene();
    let mut w = Worker::new(shipped());
    w.start(s.clone());
    let (end, seen) = run(&mut w);
    let WorkerEvent::Finished { motion, previews, .. } = end else {
        panic!("the job did not finish with a take");
    };
    // One preview per step, each the whole take.
    assert_eq!(previews, s.steps, "previews streamed");
    assert!(!seen.is_empty());
    assert!(seen.iter().all(|p| p.frame_count() == s.frames()));
    // The take forms: the first step's x̂0 is not the last one's.
    let (first, last) = (&seen[0], &seen[seen.len() - 1]);
    assert!(
        seen.len() < 2 || !same_bits(first, last),
        "the previews did not change between steps"
    );
    // The streamed job's take is bit for bit the one generated with no one watching.
    let models = Models::load(&shipped());
    let cancel = AtomicBool::new(false);
    let plain = generate(&s, &models, &mut |_, _| {}, &cancel).unwrap();
    assert!(same_bits(&motion, &plain.motion), "watching changed the take");

    // Regenerating a region streams the whole take with the region forming in it, and
    // again gives the unwatched result.
    let inpaint = Inpaint::region_secs(plain.motion.clone(), 1.0, 2.5, Vec::new()).unwrap();
    let mut again = s.clone();
    again.seed = 9;
    w.start_regenerate(s.clone(), inpaint.clone(), vec![9]);
    let (end, seen) = run(&mut w);
    let WorkerEvent::Regenerated { takes, previews, .. } = end else {
        panic!("the regeneration did not finish");
    };
    assert_eq!(previews, s.steps);
    assert!(seen.iter().all(|p| p.frame_count() == plain.motion.frame_count()));
    // Outside the region (and its blend margin) a preview is the kept take.
    let p = &seen[seen.len() - 1];
    assert_eq!(p.root_translation[..10], plain.motion.root_translation[..10]);
    let unwatched = generate_inpainted(&again, &models, &inpaint, &mut |_, _| {}, &cancel).unwrap();
    assert!(
        same_bits(&takes[0].1, &unwatched.motion),
        "watching changed the regenerated take"
    );
}

/// A live edit's job (#35) on the editor's worker (in the background): it streams no
/// previews, runs on threads of its own at the window's priority, wakes its owner when
/// it ends, and gives the same bytes as the regeneration nobody watched.
#[test]
fn a_live_job_streams_nothing_wakes_its_owner_and_is_the_unwatched_take() {
    let s = scene();
    let models = Models::load(&shipped());
    let cancel = AtomicBool::new(false);
    let plain = generate(&s, &models, &mut |_, _| {}, &cancel).unwrap();
    let inpaint = Inpaint::region_secs(plain.motion.clone(), 1.0, 2.5, Vec::new()).unwrap();
    let mut w = Worker::new(shipped()).in_background();
    let woken = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
    let count = woken.clone();
    w.set_waker(std::sync::Arc::new(move || {
        count.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
    }));
    w.start_live(s.clone(), inpaint.clone(), s.seed);
    assert!(w.is_live());
    let (end, seen) = run(&mut w);
    let WorkerEvent::Regenerated {
        takes,
        previews,
        live,
        times,
        ..
    } = end
    else {
        panic!("the live job did not finish");
    };
    assert!(live);
    assert_eq!(previews, 0, "a live job streamed previews");
    assert!(seen.is_empty());
    assert_eq!(woken.load(std::sync::atomic::Ordering::SeqCst), 1);
    assert!(times.asked <= times.thread_started && times.models_ready <= times.sent && times.sent <= times.received);
    assert!(times.stages.iter().any(|(k, _)| *k == "t2m"));
    let unwatched = generate_inpainted(&s, &models, &inpaint, &mut |_, _| {}, &cancel).unwrap();
    assert!(
        same_bits(&takes[0].1, &unwatched.motion),
        "the live job's take is not the unwatched one"
    );
}

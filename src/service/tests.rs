//! The service's own tests: read caching, yielding to writers, cells of missing missions, the
//! job pools' cancellation and deadlines.

use std::sync::Arc;
use std::time::Instant;

use super::cells::READ_YIELD;
use super::*;
use crate::cancel::Cancelled;
use crate::domain::{DemonstrationSpec, SpeciesSpec};
use crate::strategy::StrategySpec;

async fn service(_tag: &str) -> (Missions, tempfile::TempDir) {
    let dir = tempfile::tempdir().expect("temp dir");
    let store = Store::open(&dir.path().join("cocoa.db"))
        .await
        .expect("store");
    (Missions::new(store, None), dir)
}

fn species(counts: [u32; 2]) -> Vec<SpeciesSpec> {
    vec![
        SpeciesSpec {
            name: "s1".into(),
            count: counts[0],
            traits: vec![1.0, 2.0],
        },
        SpeciesSpec {
            name: "s2".into(),
            count: counts[1],
            traits: vec![2.0, 0.5],
        },
    ]
}

fn mission() -> CreateMission {
    CreateMission {
        name: "cached".into(),
        tasks: vec!["a".into(), "b".into()],
        traits: vec!["speed".into(), "payload".into()],
        species: species([3, 2]),
        strategy: StrategySpec::Random,
        horizon: 50,
        seed: 7,
        max_pending: 1,
        constraints: Default::default(),
    }
}

/// Rewards that depend on the allocation, so that the maps learn something.
fn rewards(trial: &TrialRecord) -> Vec<f64> {
    trial
        .allocation
        .rows()
        .iter()
        .enumerate()
        .map(|(m, r)| f64::from(r[0]) * (1.0 + m as f64) + 0.5 * f64::from(r[1]))
        .collect()
}

async fn cycle(missions: &Missions, id: i64) {
    let (trial, created) = missions.ask(id).await.expect("ask");
    assert!(created);
    let trial = trial.value;
    let r = rewards(&trial);
    missions
        .observe(id, trial.number, r)
        .await
        .expect("observe");
}

fn grid() -> ModelRequest {
    ModelRequest {
        points: vec![vec![0.0, 0.0], vec![3.0, 4.0], vec![7.0, 7.0]],
        normalised: false,
        task: None,
    }
}

/// The same read from a service that has cached nothing.
async fn uncached(missions: &Missions, id: i64, request: ModelRequest) -> ModelReport {
    let fresh = Missions::new(missions.store().clone(), None);
    let report = fresh.model(id, request).await.expect("fresh model");
    assert_eq!(fresh.model_computations(), 1);
    (*report).clone()
}

#[tokio::test]
async fn model_reads_are_answered_from_the_snapshot_until_the_maps_change() {
    let (missions, _dir) = service("reads").await;
    let id = missions.create(mission()).await.expect("create").mission.id;
    for _ in 0..3 {
        cycle(&missions, id).await;
    }
    let first = missions.model(id, grid()).await.expect("model");
    assert_eq!(missions.model_computations(), 1);
    assert_eq!(first.tasks.len(), 2);
    assert_eq!(first.tasks[0].observations, 3);
    assert_eq!(first.best.1.len(), 2, "one row per task");
    let again = missions.model(id, grid()).await.expect("model");
    assert!(
        Arc::ptr_eq(&first, &again),
        "the same read is not computed twice"
    );
    assert_eq!(missions.model_computations(), 1);

    // Another read of the same snapshot is computed, and only the task asked for.
    let other = ModelRequest {
        points: vec![vec![0.5, 0.5]],
        normalised: true,
        task: Some("b".into()),
    };
    let b = missions.model(id, other.clone()).await.expect("model");
    assert_eq!(missions.model_computations(), 2);
    assert_eq!(b.tasks.len(), 1);
    assert_eq!(b.tasks[0].task, "b");
    assert_eq!(b.best, first.best, "one best allocation per snapshot");

    // A suggestion leaves the maps as they were: still answered from the cache.
    let (pending, created) = missions.ask(id).await.expect("ask");
    assert!(created);
    let pending = pending.value;
    let after_ask = missions.model(id, grid()).await.expect("model");
    assert!(Arc::ptr_eq(&first, &after_ask));
    assert_eq!(missions.model_computations(), 2);
    assert_eq!(*after_ask, uncached(&missions, id, grid()).await);

    // An observation changes them: the next read is computed from the new snapshot.
    let r = rewards(&pending);
    missions
        .observe(id, pending.number, r)
        .await
        .expect("observe");
    let after_observe = missions.model(id, grid()).await.expect("model");
    assert_eq!(missions.model_computations(), 3);
    assert_eq!(after_observe.tasks[0].observations, 4);
    assert_ne!(after_observe.tasks[0].mean, first.tasks[0].mean);
    assert_eq!(*after_observe, uncached(&missions, id, grid()).await);
    let b_now = missions.model(id, other.clone()).await.expect("model");
    assert_eq!(missions.model_computations(), 4);
    assert_eq!(*b_now, uncached(&missions, id, other).await);
}

#[tokio::test]
async fn every_write_that_changes_the_maps_or_the_team_empties_the_cache() {
    let (missions, _dir) = service("writes").await;
    let id = missions.create(mission()).await.expect("create").mission.id;
    cycle(&missions, id).await;
    let mut computed = 0;
    let mut read = async |missions: &Missions| {
        let report = missions.model(id, grid()).await.expect("model");
        computed += 1;
        assert_eq!(
            missions.model_computations(),
            computed,
            "read after a write computed anew"
        );
        assert_eq!(*report, uncached(missions, id, grid()).await);
        report
    };
    let before = read(&missions).await;

    missions
        .external(id, vec![vec![2, 0], vec![1, 2]], vec![2.0, 3.0])
        .await
        .expect("external");
    let external = read(&missions).await;
    assert_eq!(
        external.tasks[0].observations,
        before.tasks[0].observations + 1
    );

    let demo = DemonstrationSpec {
        traits: vec!["speed".into(), "payload".into()],
        species: species([1, 1]),
        allocation: vec![vec![1, 0], vec![0, 1]],
        rewards: vec![1.0, 0.5],
    };
    let uploaded = missions
        .add_demonstrations(id, vec![demo])
        .await
        .expect("demonstrations");
    assert_eq!(uploaded.added, 1);
    let demonstrated = read(&missions).await;
    assert_ne!(demonstrated.tasks[0].mean, external.tasks[0].mean);

    missions
        .delete_demonstrations(id, None)
        .await
        .expect("delete demonstrations");
    let undemonstrated = read(&missions).await;
    assert_ne!(undemonstrated.tasks[0].mean, demonstrated.tasks[0].mean);

    missions
        .set_team(id, species([1, 1]), None)
        .await
        .expect("set team");
    let smaller = read(&missions).await;
    let (_, rows) = smaller.best.clone();
    for s in 0..2 {
        let used: u32 = rows.iter().map(|r| r[s]).sum();
        assert!(used <= 1, "the best allocation fits the new team: {rows:?}");
    }
}

#[tokio::test]
async fn model_reads_wait_for_the_writes_in_flight_but_not_for_ever() {
    let (missions, _dir) = service("yield").await;
    let id = missions.create(mission()).await.expect("create").mission.id;
    cycle(&missions, id).await;
    let write = missions.cells.writing();
    let read = missions.model(id, grid());
    tokio::pin!(read);
    assert!(
        tokio::time::timeout(READ_YIELD / 5, &mut read)
            .await
            .is_err(),
        "the read waits while a write is in flight"
    );
    drop(write);
    tokio::time::timeout(std::time::Duration::from_secs(30), &mut read)
        .await
        .expect("the read goes on once the write is done")
        .expect("model");
    // A write that never ends delays a read by READ_YIELD at most (plus its own work).
    let _stuck = missions.cells.writing();
    let start = Instant::now();
    let other = ModelRequest {
        task: Some("a".into()),
        ..grid()
    };
    tokio::time::timeout(
        std::time::Duration::from_secs(30),
        missions.model(id, other),
    )
    .await
    .expect("the read is not starved")
    .expect("model");
    assert!(start.elapsed() >= READ_YIELD);
}

#[tokio::test]
async fn requests_to_missing_missions_never_make_a_cell() {
    let (missions, _dir) = service("slots").await;
    let id = missions.create(mission()).await.expect("create").mission.id;
    cycle(&missions, id).await;
    assert_eq!(missions.cells.len(), 1);
    for ghost in [id + 1, id + 2, i64::MAX] {
        assert!(matches!(
            missions.ask(ghost).await,
            Err(ServiceError::NotFound { .. })
        ));
        assert!(matches!(
            missions.observe(ghost, 1, vec![1.0, 2.0]).await,
            Err(ServiceError::NotFound { .. })
        ));
        assert!(matches!(
            missions.abandon(ghost, 1).await,
            Err(ServiceError::NotFound { .. })
        ));
        assert!(matches!(
            missions.delete(ghost).await,
            Err(ServiceError::NotFound { .. })
        ));
        assert!(matches!(
            missions.model(ghost, grid()).await,
            Err(ServiceError::NotFound { .. })
        ));
    }
    assert_eq!(
        missions.cells.len(),
        1,
        "only the real mission holds a cell"
    );
    missions.delete(id).await.expect("delete");
    assert_eq!(missions.cells.len(), 0);
}

#[tokio::test]
async fn engine_jobs_stop_when_their_request_goes_and_release_their_permit_only_then() {
    let (missions, _dir) = service("jobs").await;
    let started = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let flag = started.clone();
    let job = missions.jobs.run(move || {
        flag.store(true, std::sync::atomic::Ordering::SeqCst);
        // Busy engine work that checks the ambient token, as the engine's loops do.
        loop {
            crate::cancel::check()?;
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        #[allow(unreachable_code)]
        Ok(())
    });
    let result = tokio::time::timeout(std::time::Duration::from_millis(300), job).await;
    assert!(result.is_err(), "the job runs until its request goes");
    assert!(started.load(std::sync::atomic::Ordering::SeqCst));
    // The request future was dropped: the job stops within a few checks.
    let start = Instant::now();
    while missions.engine_jobs_running() > 0 {
        assert!(
            start.elapsed() < std::time::Duration::from_millis(500),
            "the job stops"
        );
        tokio::time::sleep(std::time::Duration::from_millis(5)).await;
    }
    assert_eq!(
        missions.jobs.permits.available_permits(),
        std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get),
        "the permit came back once the job ended"
    );
    // A shut-down service refuses new work with a cancellation.
    missions.shutdown();
    let refused = missions.jobs.run(|| Ok(())).await;
    assert!(matches!(
        refused,
        Err(ServiceError::Cancelled(Cancelled::Requested))
    ));
}

#[tokio::test]
async fn engine_jobs_past_their_deadline_are_cancelled() {
    let dir = tempfile::tempdir().expect("temp dir");
    let store = Store::open(&dir.path().join("cocoa.db"))
        .await
        .expect("store");
    let missions = Missions::with_limits(
        store,
        None,
        Limits {
            engine_timeout: std::time::Duration::from_millis(100),
        },
    );
    let start = Instant::now();
    let out: Result<(), ServiceError> = missions
        .jobs
        .run(|| {
            loop {
                crate::cancel::check()?;
                std::thread::sleep(std::time::Duration::from_millis(1));
            }
        })
        .await;
    assert!(matches!(
        out,
        Err(ServiceError::Cancelled(Cancelled::Deadline))
    ));
    assert!(start.elapsed() < std::time::Duration::from_secs(2));
}

#[tokio::test]
async fn model_reads_are_checked_against_the_snapshot() {
    let (missions, _dir) = service("checks").await;
    let id = missions.create(mission()).await.expect("create").mission.id;
    let wrong = ModelRequest {
        points: vec![vec![1.0, 2.0], vec![1.0]],
        normalised: false,
        task: None,
    };
    match missions.model(id, wrong).await {
        Err(ServiceError::Invalid { field, .. }) => assert_eq!(field, "points[1]"),
        other => panic!("expected invalid points, got {other:?}"),
    }
    let unknown = ModelRequest {
        task: Some("c".into()),
        ..grid()
    };
    match missions.model(id, unknown).await {
        Err(ServiceError::Invalid { field, .. }) => assert_eq!(field, "task"),
        other => panic!("expected an unknown task, got {other:?}"),
    }
    assert!(matches!(
        missions.model(id + 1, grid()).await,
        Err(ServiceError::NotFound { .. })
    ));
    assert_eq!(missions.model_computations(), 0);
}

async fn stored_engine(missions: &Missions, id: i64) -> crate::store::StoredEngine {
    let stored = missions.store().engine(id).await.expect("read");
    stored.expect("mission")
}

#[tokio::test]
async fn a_graceful_stop_leaves_factors_that_the_next_load_takes_and_deletes() {
    let (missions, dir) = service("factors").await;
    let cache = FactorCache::new(dir.path().join("cocoa.db-factors")).of_any_size();
    missions.use_factor_cache(cache.clone());
    let id = missions.create(mission()).await.expect("create").mission.id;
    for _ in 0..12 {
        cycle(&missions, id).await;
    }
    let far = std::time::Instant::now() + std::time::Duration::from_secs(30);
    let saved = missions.save_factors(far).await;
    assert_eq!(saved.missions, 1, "{saved:?}");
    let file = cache.dir().join(format!("mission-{id}.factors"));
    assert!(file.is_file());
    let held = missions.snapshot(id).await.expect("engine").engine;

    // A daemon started afresh on the same database takes the file (and deletes it) and has the
    // same engine: the same factors, head and predictions, bit for bit.
    let restarted = Missions::new(missions.store().clone(), None);
    restarted.use_factor_cache(cache.clone());
    let stored = stored_engine(&missions, id).await;
    assert!(
        cache.take(id, &stored.record).is_some(),
        "the file matches the stored engine"
    );
    assert!(!file.exists(), "a file is read once");
    missions.save_factors(far).await;
    let loaded = restarted.snapshot(id).await.expect("engine").engine;
    assert!(!file.exists());
    assert_eq!(loaded.head(), held.head());
    assert_eq!(loaded.factors(), held.factors());
    let probe = held.history()[0].allocation.clone();
    let bits = |m: &Mission| -> Vec<(u64, u64)> {
        m.predict_allocation(&probe)
            .expect("predict")
            .iter()
            .map(|(a, b)| (a.to_bits(), b.to_bits()))
            .collect()
    };
    assert_eq!(bits(&loaded), bits(&held));

    // A file written before the mission moved on is stale: ignored, and deleted.
    missions.save_factors(far).await;
    cycle(&missions, id).await;
    let stored = stored_engine(&missions, id).await;
    assert!(cache.take(id, &stored.record).is_none());
    assert!(!file.exists());

    // A damaged file is ignored too.
    missions.save_factors(far).await;
    let mut bytes = std::fs::read(&file).expect("file");
    let middle = bytes.len() / 2;
    bytes[middle] ^= 1;
    std::fs::write(&file, &bytes).expect("write");
    assert!(cache.take(id, &stored.record).is_none());

    // Deleting the mission deletes its file.
    missions.save_factors(far).await;
    assert!(file.exists());
    missions.delete(id).await.expect("delete");
    assert!(!file.exists());
}

use cocoa::store::Db;

use crate::helpers::spawn_app;

#[tokio::test]
async fn healthz_answers_ok_on_a_fresh_database() {
    let app = spawn_app().await;
    let health = app.health().await;
    assert_eq!(health["status"], "ok");
    if let Db::Sqlite(path) = &app.db {
        assert!(path.exists(), "the database file is created on first start");
    }
    app.stop().await;
}

#[tokio::test]
async fn unknown_paths_are_404() {
    let app = spawn_app().await;
    let (status, _) = app.get("/no-such-thing").await;
    assert_eq!(status, 404);
    app.stop().await;
}

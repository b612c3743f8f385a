//! The HTTP surface: the router, its middleware and its OpenAPI description.
//!
//! Routes are registered through `utoipa-axum`, so the router and `openapi.yaml` come from the
//! same list and cannot drift (a test compares the committed file with [`openapi_yaml`]).
//! Handlers translate requests into domain values and back; they never hold SQL or numerics.

mod auth;
mod dashboard;
mod dto;
mod error;
mod extract;
mod guard;
mod metrics;
mod routes;
pub(crate) mod server;
mod tokens;

use std::sync::Arc;

use axum::extract::{DefaultBodyLimit, State};
use axum::http::{StatusCode, header};
use axum::response::IntoResponse;
use axum::{Json, Router};
use tower_http::trace::TraceLayer;
use utoipa::OpenApi;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

pub use auth::AuthPolicy;
pub use dto::*;
pub use error::{ApiError, Problem};
pub use guard::{HostPolicy, REQUEST_TIMEOUT};
pub use metrics::Metrics;

use crate::service::{Limits, Missions};
use crate::store::Store;

/// Largest request body accepted, in bytes.
pub const BODY_LIMIT: usize = 1 << 20;

/// Shared state of every handler: the services, never the store itself.
#[derive(Clone)]
pub struct AppState {
    pub missions: Arc<Missions>,
    pub metrics: Arc<Metrics>,
    /// The `Host` names served (see [`HostPolicy`]).
    pub hosts: Arc<HostPolicy>,
    /// The database's API tokens.
    pub tokens: Arc<crate::auth::Tokens>,
    /// How requests are authenticated.
    pub auth: AuthPolicy,
}

impl AppState {
    pub fn new(store: Store) -> Self {
        Self::with_limits(store, Limits::default())
    }

    pub fn with_limits(store: Store, limits: Limits) -> Self {
        let metrics = Arc::new(Metrics::new());
        let missions = Arc::new(Missions::with_limits(
            store.clone(),
            Some(metrics.clone()),
            limits,
        ));
        AppState {
            tokens: Arc::new(crate::auth::Tokens::new(store)),
            missions,
            metrics,
            hosts: Arc::default(),
            auth: AuthPolicy::default(),
        }
    }
}

#[derive(OpenApi)]
#[openapi(
    info(
        title = "cocoa",
        description = "Online learning of multi-robot coalitions for concurrent tasks with unknown trait-reward maps.\nErrors are application/problem+json bodies with a stable `type`, the status, a `detail` naming the field, and the `field`.",
        license(name = "Apache-2.0")
    ),
    tags(
        (name = "missions", description = "Missions, their teams and their models"),
        (name = "trials", description = "Ask for coalitions, post observed rewards"),
        (name = "demonstrations", description = "Past trials of possibly other teams that warm-start the maps"),
        (name = "service", description = "Health, metrics, this document"),
        (name = "tokens", description = "API tokens (admin scope)")
    ),
    modifiers(&BearerScheme)
)]
struct ApiDoc;

/// Declares the `bearer` security scheme: `Authorization: Bearer <token>`; the scope a route
/// needs (`read`, `write`, `admin`) is listed with it.
struct BearerScheme;

impl utoipa::Modify for BearerScheme {
    fn modify(&self, openapi: &mut utoipa::openapi::OpenApi) {
        use utoipa::openapi::security::{HttpAuthScheme, HttpBuilder, SecurityScheme};
        let components = openapi.components.get_or_insert_with(Default::default);
        components.add_security_scheme(
            "bearer",
            SecurityScheme::Http(
                HttpBuilder::new()
                    .scheme(HttpAuthScheme::Bearer)
                    .description(Some(
                        "An API token (`cocoa token create`): read, write or admin scope, optionally limited to missions",
                    ))
                    .build(),
            ),
        );
    }
}

fn api() -> OpenApiRouter<AppState> {
    OpenApiRouter::with_openapi(ApiDoc::openapi())
        .routes(routes!(healthz))
        .routes(routes!(metrics_text))
        .routes(routes!(openapi_document))
        .routes(routes!(routes::create_mission, routes::list_missions))
        .routes(routes!(routes::get_mission, routes::delete_mission))
        .routes(routes!(routes::post_trial, routes::list_trials))
        .routes(routes!(routes::get_trial))
        .routes(routes!(routes::observe))
        .routes(routes!(routes::abandon))
        .routes(routes!(routes::put_team))
        .routes(routes!(routes::get_model))
        .routes(routes!(
            routes::upload_demonstrations,
            routes::list_demonstrations,
            routes::delete_demonstrations
        ))
        .routes(routes!(routes::delete_demonstration))
        .routes(routes!(tokens::create_token, tokens::list_tokens))
        .routes(routes!(tokens::revoke_token))
}

/// The OpenAPI document of the service.
pub fn openapi() -> utoipa::openapi::OpenApi {
    api().split_for_parts().1
}

/// The OpenAPI document of the service, as YAML.
pub fn openapi_yaml() -> String {
    openapi().to_yaml().expect("the document serialises")
}

impl AppState {
    /// Serves these `Host` names (the default: `localhost` and IP addresses only).
    pub fn with_hosts(mut self, hosts: HostPolicy) -> Self {
        self.hosts = Arc::new(hosts);
        self
    }

    /// Authenticates requests this way (the default: [`AuthPolicy::default`]).
    pub fn with_auth(mut self, auth: AuthPolicy) -> Self {
        self.auth = auth;
        self
    }
}

/// The whole router of the service.
pub fn router(state: AppState) -> Router {
    let (router, _) = api().split_for_parts();
    router
        .merge(dashboard::routes())
        .fallback(|| async { ApiError::not_found("no such route") })
        .method_not_allowed_fallback(|| async {
            ApiError::status(
                StatusCode::METHOD_NOT_ALLOWED,
                "method-not-allowed",
                "this route does not take that method",
            )
        })
        .layer(axum::middleware::from_fn_with_state(
            state.clone(),
            metrics::track,
        ))
        .layer(DefaultBodyLimit::max(BODY_LIMIT))
        .layer(axum::middleware::from_fn_with_state(
            state.clone(),
            auth::enforce,
        ))
        .layer(axum::middleware::from_fn_with_state(
            state.clone(),
            guard::guard,
        ))
        .layer(axum::middleware::from_fn(error::log_internal))
        .layer(TraceLayer::new_for_http())
        .with_state(state)
}

/// Liveness and database reachability.
#[utoipa::path(get, path = "/healthz", tag = "service",
    responses((status = 200, description = "OK", body = Health), (status = 503, description = "Unavailable", body = Problem, content_type = "application/problem+json")))]
async fn healthz(State(state): State<AppState>) -> Result<Json<Health>, ApiError> {
    match state.missions.ping().await {
        Ok(()) => Ok(Json(Health {
            status: "ok".into(),
            version: env!("CARGO_PKG_VERSION").into(),
        })),
        Err(err) => {
            tracing::error!(error = %err, "health check failed");
            Err(ApiError::unavailable(
                "unavailable",
                "the database does not answer",
                2,
            ))
        }
    }
}

/// Prometheus metrics: requests, latencies, suggestion timings.
#[utoipa::path(get, path = "/metrics", tag = "service", security(("bearer" = ["read"]), ()),
    responses((status = 200, description = "OpenMetrics text format", content_type = "application/openmetrics-text"), error::Errors))]
async fn metrics_text(State(state): State<AppState>) -> impl IntoResponse {
    state
        .metrics
        .set_engine_jobs(state.missions.engine_jobs_running());
    (
        [(
            header::CONTENT_TYPE,
            "application/openmetrics-text; version=1.0.0; charset=utf-8",
        )],
        state.metrics.render(),
    )
}

/// This document.
#[utoipa::path(get, path = "/openapi.yaml", tag = "service",
    responses((status = 200, description = "OpenAPI 3.1 document", content_type = "application/yaml")))]
async fn openapi_document() -> impl IntoResponse {
    ([(header::CONTENT_TYPE, "application/yaml")], openapi_yaml())
}

//! Prometheus metrics: requests by route and status, request latency by route, and the time
//! spent computing suggestions.

use std::sync::Mutex;
use std::time::Instant;

use axum::extract::{MatchedPath, Request, State};
use axum::middleware::Next;
use axum::response::Response;
use prometheus_client::encoding::text::encode;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::{Histogram, exponential_buckets};
use prometheus_client::registry::Registry;

use super::AppState;
use crate::service::SuggestTimer;

type Labels = Vec<(String, String)>;

fn latency_histogram() -> Histogram {
    Histogram::new(exponential_buckets(0.0002, 2.0, 18))
}

pub struct Metrics {
    registry: Mutex<Registry>,
    requests: Family<Labels, Counter>,
    latency: Family<Labels, Histogram, fn() -> Histogram>,
    suggest: Histogram,
    engine_jobs: Gauge,
    kept_posteriors: Gauge,
}

impl Default for Metrics {
    fn default() -> Self {
        Self::new()
    }
}

impl Metrics {
    pub fn new() -> Self {
        let mut registry = Registry::default();
        let requests = Family::<Labels, Counter>::default();
        let latency =
            Family::<Labels, Histogram, fn() -> Histogram>::new_with_constructor(latency_histogram);
        let suggest = latency_histogram();
        registry.register(
            "cocoa_http_requests",
            "HTTP requests by method, route and status",
            requests.clone(),
        );
        registry.register(
            "cocoa_http_request_duration_seconds",
            "HTTP request latency by method and route",
            latency.clone(),
        );
        registry.register(
            "cocoa_suggest_duration_seconds",
            "Time the engine spends computing one suggestion (excluding queueing and persistence)",
            suggest.clone(),
        );
        let engine_jobs = Gauge::default();
        registry.register(
            "cocoa_engine_jobs_running",
            "Engine jobs (suggestions, refits, model reads) running now, including cancelled ones still stopping",
            engine_jobs.clone(),
        );
        let kept_posteriors = Gauge::default();
        registry.register(
            "cocoa_kept_posterior_bytes",
            "Bytes of box posteriors the engines keep between suggestions (at most 512 MiB)",
            kept_posteriors.clone(),
        );
        Metrics {
            registry: Mutex::new(registry),
            requests,
            latency,
            suggest,
            engine_jobs,
            kept_posteriors,
        }
    }

    /// Sets the number of engine jobs running (read from the service when rendering).
    pub fn set_engine_jobs(&self, running: usize) {
        self.engine_jobs
            .set(i64::try_from(running).unwrap_or(i64::MAX));
    }

    pub fn render(&self) -> String {
        let bytes = crate::gp::kept_total().saturating_mul(std::mem::size_of::<f64>());
        self.kept_posteriors
            .set(i64::try_from(bytes).unwrap_or(i64::MAX));
        let mut out = String::new();
        encode(&mut out, &self.registry.lock().expect("registry lock")).expect("metrics encode");
        out
    }
}

impl SuggestTimer for Metrics {
    fn observe(&self, seconds: f64) {
        self.suggest.observe(seconds);
    }
}

/// Middleware: counts and times every request by its route template.
pub async fn track(State(state): State<AppState>, request: Request, next: Next) -> Response {
    let route = request
        .extensions()
        .get::<MatchedPath>()
        .map_or_else(|| "unmatched".to_string(), |p| p.as_str().to_string());
    let method = request.method().to_string();
    let method_label = method.clone();
    let start = Instant::now();
    let response = next.run(request).await;
    let status = response.status().as_u16().to_string();
    state
        .metrics
        .requests
        .get_or_create(&vec![
            ("method".into(), method),
            ("route".into(), route.clone()),
            ("status".into(), status),
        ])
        .inc();
    state
        .metrics
        .latency
        .get_or_create(&vec![
            ("method".into(), method_label),
            ("route".into(), route),
        ])
        .observe(start.elapsed().as_secs_f64());
    response
}

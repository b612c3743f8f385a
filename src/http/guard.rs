//! What every request passes before a handler sees it, and what every response carries.
//!
//! - **Host allow-list** (DNS rebinding): a browser tricked into resolving an attacker's name to
//!   127.0.0.1 still sends the attacker's name as `Host`. Only `localhost`, IP addresses (a
//!   rebinding attack needs a name) and the names given with `--allowed-host` are served;
//!   other names get 421.
//! - **Cross-origin writes**: a browser sends `Origin` with every cross-origin POST, PUT or
//!   DELETE, also the "simple" ones that need no preflight. A write whose `Origin` is not the
//!   daemon's own is refused with 403, so no web page can drive a daemon on localhost.
//! - **Security headers** on every response: the dashboard loads only its own script and style
//!   (`Content-Security-Policy: default-src 'self'; img-src 'self' data:; frame-ancestors 'none'`), nothing is
//!   sniffed, nothing is framed.
//! - **Sizes**: a request target over [`MAX_URI`] answers 414, headers over [`MAX_HEADERS`]
//!   431, both as problem+json (hyper itself refuses only far larger ones, with a bare 431).
//! - **A deadline per request** that answers 503 problem+json with `Retry-After` (dropping the
//!   handler cancels its engine work).

use std::collections::HashSet;
use std::time::Duration;

use axum::extract::{Request, State};
use axum::http::{HeaderValue, Method, StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

use super::AppState;
use super::error::ApiError;

/// The host names (without port) a request's `Host` may carry.
#[derive(Debug, Clone)]
pub struct HostPolicy {
    names: HashSet<String>,
}

impl Default for HostPolicy {
    fn default() -> Self {
        HostPolicy::new(&[])
    }
}

impl HostPolicy {
    /// `localhost` and `extra` (names or `name:port`; the port is ignored: a rebinding attack
    /// cannot choose it). IP addresses, the bound one among them, need no entry.
    pub fn new(extra: &[String]) -> Self {
        let names = std::iter::once("localhost")
            .chain(extra.iter().map(|e| host_of(e)))
            .map(str::to_ascii_lowercase)
            .collect();
        HostPolicy { names }
    }

    /// Whether a `Host` header value (`name` or `name:port`) is allowed: an allowed name, or
    /// an IP address (v4, or v6 in brackets).
    pub fn allows(&self, host: &str) -> bool {
        let name = host_of(host).to_ascii_lowercase();
        if self.names.contains(&name) {
            return true;
        }
        let bare = name
            .strip_prefix('[')
            .and_then(|n| n.strip_suffix(']'))
            .unwrap_or(&name);
        bare.parse::<std::net::IpAddr>().is_ok()
    }
}

/// The host part of `name`, `name:port`, `[v6]` or `[v6]:port`.
fn host_of(value: &str) -> &str {
    if value.starts_with('[') {
        return value.find(']').map_or(value, |end| &value[..=end]);
    }
    match value.rsplit_once(':') {
        Some((name, port)) if !name.contains(':') && port.chars().all(|c| c.is_ascii_digit()) => {
            name
        }
        _ => value,
    }
}

/// The authority (`host:port`) of an `Origin` value such as `http://localhost:8080`.
fn origin_authority(origin: &str) -> Option<&str> {
    let rest = origin.split_once("://")?.1;
    Some(rest.split('/').next().unwrap_or(rest))
}

/// Longest a request may take before the daemon answers 503.
pub const REQUEST_TIMEOUT: Duration = Duration::from_secs(120);

/// Checks `Host` and `Origin`, bounds the request's time, and adds the security headers.
pub async fn guard(State(state): State<AppState>, request: Request, next: Next) -> Response {
    let host = request
        .headers()
        .get(header::HOST)
        .map(|h| h.to_str().unwrap_or("").to_string())
        .or_else(|| request.uri().authority().map(|a| a.to_string()));
    let mut response = match check(&state.hosts, &request, host.as_deref()) {
        Err(refusal) => refusal.into_response(),
        Ok(()) => match tokio::time::timeout(REQUEST_TIMEOUT, next.run(request)).await {
            Ok(response) => response,
            Err(_) => ApiError::unavailable(
                "timeout",
                format!(
                    "the request took longer than {} s and was stopped",
                    REQUEST_TIMEOUT.as_secs()
                ),
                5,
            )
            .into_response(),
        },
    };
    let headers = response.headers_mut();
    headers.insert(
        header::CONTENT_SECURITY_POLICY,
        HeaderValue::from_static(
            "default-src 'self'; img-src 'self' data:; frame-ancestors 'none'",
        ),
    );
    headers.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    );
    headers.insert(header::X_FRAME_OPTIONS, HeaderValue::from_static("DENY"));
    headers.insert(
        header::REFERRER_POLICY,
        HeaderValue::from_static("no-referrer"),
    );
    response
}

/// Longest request target (path and query) served: just under the 64 KiB the `http` crate can
/// parse at all (hyper answers longer ones with a bare 414).
pub const MAX_URI: usize = 60 << 10;
/// Most bytes of header names and values served.
pub const MAX_HEADERS: usize = 64 << 10;

fn check(policy: &HostPolicy, request: &Request, host: Option<&str>) -> Result<(), ApiError> {
    let uri = request
        .uri()
        .path_and_query()
        .map_or(0, |p| p.as_str().len());
    if uri > MAX_URI {
        return Err(ApiError::status(
            StatusCode::URI_TOO_LONG,
            "uri-too-long",
            format!("the request target is {uri} bytes; at most {MAX_URI}"),
        ));
    }
    let headers: usize = request
        .headers()
        .iter()
        .map(|(k, v)| k.as_str().len() + v.len())
        .sum();
    if headers > MAX_HEADERS {
        return Err(ApiError::status(
            StatusCode::REQUEST_HEADER_FIELDS_TOO_LARGE,
            "headers-too-large",
            format!("the headers are {headers} bytes; at most {MAX_HEADERS}"),
        ));
    }
    if let Some(host) = host
        && !policy.allows(host)
    {
        return Err(ApiError::status(
            StatusCode::MISDIRECTED_REQUEST,
            "misdirected-request",
            format!(
                "Host {host:?} is not served here; start the daemon with --allowed-host {} to serve it",
                host_of(host)
            ),
        ));
    }
    let unsafe_method = !matches!(
        *request.method(),
        Method::GET | Method::HEAD | Method::OPTIONS
    );
    if unsafe_method && let Some(origin) = request.headers().get(header::ORIGIN) {
        let origin = origin.to_str().unwrap_or("");
        let same = host
            .is_some_and(|h| origin_authority(origin).is_some_and(|a| a.eq_ignore_ascii_case(h)));
        if !same {
            return Err(ApiError::status(
                StatusCode::FORBIDDEN,
                "cross-origin",
                format!("writes from another origin ({origin:?}) are refused"),
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hosts_are_matched_without_their_port() {
        let policy = HostPolicy::new(&["Cocoa.Example.org".into()]);
        for ok in [
            "localhost",
            "localhost:8080",
            "127.0.0.1:1",
            "127.5.0.1",
            "[::1]:8080",
            "10.1.2.3:8080",
            "10.1.2.4",
            "[fe80::1]:80",
            "cocoa.example.org",
            "COCOA.example.org:443",
        ] {
            assert!(policy.allows(ok), "{ok}");
        }
        for bad in [
            "evil.example",
            "evil.example:8080",
            "10.1.2.3.evil",
            "localhost.evil",
            "",
        ] {
            assert!(!policy.allows(bad), "{bad}");
        }
    }

    #[test]
    fn origins_give_their_authority() {
        assert_eq!(
            origin_authority("http://localhost:8080"),
            Some("localhost:8080")
        );
        assert_eq!(origin_authority("null"), None);
        assert_eq!(origin_authority("https://a.b/c"), Some("a.b"));
    }
}

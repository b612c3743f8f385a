//! Extractors whose rejections are our problem bodies: JSON with the path of the bad field
//! (through `serde_path_to_error`), query strings likewise.

use axum::body::Bytes;
use axum::extract::rejection::BytesRejection;
use axum::extract::{FromRequest, FromRequestParts, Request};
use axum::http::StatusCode;
use axum::http::request::Parts;
use serde::de::DeserializeOwned;

use super::error::ApiError;

/// A JSON object body; an empty body is treated as `{}`. A body that is not empty must say
/// `Content-Type: application/json` (so that a web page cannot send one with a type-less or
/// form-typed body) and be an object (serde would read a struct from an array too).
pub struct ApiJson<T>(pub T);

fn from_json<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, ApiError> {
    let bytes: &[u8] = if bytes.iter().all(u8::is_ascii_whitespace) {
        b"{}"
    } else {
        bytes
    };
    if bytes.iter().find(|b| !b.is_ascii_whitespace()) != Some(&b'{') {
        return Err(ApiError::malformed("the body must be a JSON object", None));
    }
    let de = &mut serde_json::Deserializer::from_slice(bytes);
    serde_path_to_error::deserialize(de).map_err(|err| {
        let path = err.path().to_string();
        let inner = err.into_inner();
        let field = (path != ".").then_some(path.clone());
        let detail = match &field {
            Some(f) => format!("{f}: {inner}"),
            None => format!("invalid JSON body: {inner}"),
        };
        ApiError::malformed(detail, field)
    })
}

impl<S: Send + Sync, T: DeserializeOwned> FromRequest<S> for ApiJson<T> {
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, Self::Rejection> {
        let content_type = req
            .headers()
            .get(axum::http::header::CONTENT_TYPE)
            .map(|ct| ct.to_str().unwrap_or("").to_string());
        let bytes = Bytes::from_request(req, state)
            .await
            .map_err(body_rejection)?;
        let empty = bytes.iter().all(u8::is_ascii_whitespace);
        let refused = match content_type.as_deref() {
            Some(ct) if is_json(ct) => None,
            None if empty => None,
            None => Some("Content-Type is missing: a JSON body must say application/json".into()),
            Some(ct) => Some(format!("Content-Type must be application/json, not {ct:?}")),
        };
        if let Some(detail) = refused {
            return Err(ApiError::status(
                StatusCode::UNSUPPORTED_MEDIA_TYPE,
                "unsupported-media-type",
                detail,
            ));
        }
        Ok(ApiJson(from_json(&bytes)?))
    }
}

/// A body that could not be read: over the limit (413) or broken off (400).
pub fn body_rejection(e: BytesRejection) -> ApiError {
    let status = e.status();
    if status == StatusCode::PAYLOAD_TOO_LARGE {
        ApiError::status(
            status,
            "payload-too-large",
            "the body is larger than the limit",
        )
    } else {
        ApiError::status(status, "malformed-body", e.body_text())
    }
}

/// Whether a Content-Type names JSON (`application/json`, with or without parameters).
pub fn is_json(content_type: &str) -> bool {
    content_type
        .split(';')
        .next()
        .is_some_and(|t| t.trim().eq_ignore_ascii_case("application/json"))
}

/// Path parameters parsed into `T`; a parameter that does not parse (`abc`, `1.5`, an id past
/// `i64`) is a 400 problem naming it.
pub struct ApiPath<T>(pub T);

impl<S: Send + Sync, T: DeserializeOwned + Send> FromRequestParts<S> for ApiPath<T> {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, Self::Rejection> {
        use axum::extract::path::ErrorKind;
        match axum::extract::Path::<T>::from_request_parts(parts, state).await {
            Ok(p) => Ok(ApiPath(p.0)),
            Err(axum::extract::rejection::PathRejection::FailedToDeserializePathParams(e)) => {
                let detail = e.body_text();
                let (key, value) = match e.into_kind() {
                    ErrorKind::ParseErrorAtKey { key, value, .. } => (key, value),
                    ErrorKind::ParseErrorAtIndex { index, value, .. } => {
                        (parameter_name(parts, index), value)
                    }
                    ErrorKind::ParseError { value, .. } => (parameter_name(parts, 0), value),
                    ErrorKind::InvalidUtf8InPathParam { key } => {
                        return Err(ApiError::invalid(
                            key.clone(),
                            format!("{key}: not valid UTF-8"),
                        ));
                    }
                    _ => return Err(ApiError::invalid("path", format!("path: {detail}"))),
                };
                Err(ApiError::invalid(
                    key.clone(),
                    format!(
                        "{key}: {value:?} is not an integer between 1 and {}",
                        i64::MAX
                    ),
                ))
            }
            Err(e) => Err(ApiError::invalid(
                "path",
                format!("path: {}", e.body_text()),
            )),
        }
    }
}

/// The name of the `index`-th parameter of the matched route (`{id}`, `{number}`, ...).
fn parameter_name(parts: &Parts, index: usize) -> String {
    parts
        .extensions
        .get::<axum::extract::MatchedPath>()
        .and_then(|p| {
            p.as_str()
                .split('/')
                .filter_map(|seg| seg.strip_prefix('{')?.strip_suffix('}'))
                .nth(index)
                .map(String::from)
        })
        .unwrap_or_else(|| "path".into())
}

/// A query string parsed into `T`.
pub struct ApiQuery<T>(pub T);

impl<S: Send + Sync, T: DeserializeOwned> FromRequestParts<S> for ApiQuery<T> {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, _state: &S) -> Result<Self, Self::Rejection> {
        axum::extract::Query::<T>::try_from_uri(&parts.uri)
            .map(|q| ApiQuery(q.0))
            .map_err(|e| ApiError::invalid("query", e.body_text()))
    }
}

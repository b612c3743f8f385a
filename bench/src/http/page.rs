//! What the dashboard page polls, from the page itself: the `POLLING` object of the script the
//! daemon serves at `/dashboard/app.js` (its periods, heat-map grid, point rounding and request
//! paths), read between the script's marker lines as JSON, and the page's `apiPath` filling
//! those paths. Values are written as the page writes them: numbers as ECMAScript's
//! `Number.prototype.toString` (what `String(x)` and `JSON.stringify` use), text as
//! `encodeURIComponent`.

use std::collections::BTreeMap;
use std::time::Duration;

use anyhow::{Context, bail, ensure};
use serde::Deserialize;

use super::client::Client;

const SCRIPT: &str = "/dashboard/app.js";
const BEGIN: &str = "// polling definition: begin";
const END: &str = "// polling definition: end";
const DECLARATION: &str = "const POLLING =";

/// The page's polling definition.
#[derive(Debug, Clone, Deserialize)]
pub(super) struct Polling {
    poll_ms: u64,
    model_min_ms: u64,
    /// Heat-map grid side.
    pub(super) grid: usize,
    /// Points are rounded to multiples of 1 / `point_scale`.
    pub(super) point_scale: f64,
    paths: BTreeMap<String, String>,
}

impl Polling {
    /// Reads the definition from the script the daemon serves.
    pub(super) async fn served(client: &mut Client) -> anyhow::Result<Polling> {
        let answer = client.get(SCRIPT).await?;
        ensure!(answer.ok(), "GET {SCRIPT}: status {}", answer.status);
        Polling::from_script(&String::from_utf8_lossy(&answer.body))
            .with_context(|| format!("the polling definition of {SCRIPT}"))
    }

    pub(super) fn from_script(script: &str) -> anyhow::Result<Polling> {
        let start = script
            .find(BEGIN)
            .with_context(|| format!("no line {BEGIN:?}"))?;
        let rest = &script[start + BEGIN.len()..];
        let end = rest.find(END).with_context(|| format!("no line {END:?}"))?;
        let object = rest[..end]
            .trim()
            .strip_prefix(DECLARATION)
            .with_context(|| format!("the definition does not start with {DECLARATION:?}"))?
            .trim()
            .strip_suffix(';')
            .context("the definition does not end with `;`")?;
        let polling: Polling =
            serde_json::from_str(object).context("the object is not this JSON")?;
        ensure!(
            polling.grid >= 2,
            "a grid of {} points a side",
            polling.grid
        );
        // Every path fills with the values the page gives it.
        let vars = [("id", "1"), ("points", "[]"), ("task", "t")];
        for name in ["missions", "mission", "trials", "model"] {
            polling.path(name, &vars, &[])?;
        }
        Ok(polling)
    }

    pub(super) fn poll(&self) -> Duration {
        Duration::from_millis(self.poll_ms)
    }

    pub(super) fn model_min(&self) -> Duration {
        Duration::from_millis(self.model_min_ms)
    }

    /// The page's `apiPath(name, vars, optional)`: each `{key}` of the path replaced by its
    /// value in `vars`, then each optional parameter with a value appended as `&key=value`.
    pub(super) fn path(
        &self,
        name: &str,
        vars: &[(&str, &str)],
        optional: &[(&str, Option<&str>)],
    ) -> anyhow::Result<String> {
        let template = self
            .paths
            .get(name)
            .with_context(|| format!("the page has no path {name:?}"))?;
        let mut path = String::with_capacity(template.len());
        let mut rest = template.as_str();
        while let Some(open) = rest.find('{') {
            path.push_str(&rest[..open]);
            let close = rest[open..]
                .find('}')
                .with_context(|| format!("path {template:?}: an unclosed {{"))?;
            let key = &rest[open + 1..open + close];
            let Some((_, value)) = vars.iter().find(|(k, _)| *k == key) else {
                bail!("path {template:?}: no value for {{{key}}}");
            };
            path.push_str(&encode_component(value));
            rest = &rest[open + close + 1..];
        }
        path.push_str(rest);
        for (key, value) in optional {
            if let Some(value) = value {
                path.push_str(&format!("&{key}={}", encode_component(value)));
            }
        }
        Ok(path)
    }

    /// A coordinate as the page rounds it.
    pub(super) fn round(&self, v: f64) -> f64 {
        (v * self.point_scale).round() / self.point_scale
    }
}

/// A number as ECMAScript's `Number.prototype.toString` writes it (`null` for a non-finite
/// one, as `JSON.stringify` does).
pub(super) fn js_number(x: f64) -> String {
    if !x.is_finite() {
        return "null".into();
    }
    if x == 0.0 {
        return "0".into();
    }
    // The shortest digits that round-trip, and the exponent: "d.ddde-n" or "de+n".
    let exp_form = format!("{:e}", x.abs());
    let (mantissa, exponent) = exp_form.split_once('e').unwrap_or((&exp_form, "0"));
    let digits: String = mantissa.chars().filter(char::is_ascii_digit).collect();
    let k = digits.len() as i64;
    let n = exponent.parse::<i64>().unwrap_or(0) + 1;
    let body = if k <= n && n <= 21 {
        format!("{digits}{}", "0".repeat((n - k) as usize))
    } else if 0 < n && n <= 21 {
        format!("{}.{}", &digits[..n as usize], &digits[n as usize..])
    } else if -6 < n && n <= 0 {
        format!("0.{}{digits}", "0".repeat((-n) as usize))
    } else {
        let e = n - 1;
        let sign = if e < 0 { '-' } else { '+' };
        match digits.split_at(1) {
            (first, "") => format!("{first}e{sign}{}", e.abs()),
            (first, more) => format!("{first}.{more}e{sign}{}", e.abs()),
        }
    };
    if x < 0.0 { format!("-{body}") } else { body }
}

/// `encodeURIComponent`.
pub(super) fn encode_component(text: &str) -> String {
    let mut out = String::with_capacity(text.len() * 3);
    for b in text.bytes() {
        if b.is_ascii_alphanumeric() || b"-_.!~*'()".contains(&b) {
            out.push(char::from(b));
        } else {
            out.push_str(&format!("%{b:02X}"));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The script the daemon serves.
    const APP_JS: &str = include_str!("../../../assets/dashboard/app.js");

    #[test]
    fn the_served_script_defines_the_polling() {
        let polling = Polling::from_script(APP_JS).expect("the page's definition");
        assert!(polling.grid >= 2 && polling.poll_ms > 0);
        let path = polling
            .path(
                "trials",
                &[("id", "7")],
                &[("since_revision", Some("3")), ("after", None)],
            )
            .expect("a path");
        assert!(path.starts_with("/v1/missions/7/trials?"), "{path}");
        assert!(path.ends_with("&since_revision=3"), "{path}");
        let model = polling
            .path(
                "model",
                &[("id", "7"), ("points", "[[1,2]]"), ("task", "a b")],
                &[],
            )
            .expect("a path");
        assert!(
            model.contains("%5B%5B1%2C2%5D%5D") && model.contains("a%20b"),
            "{model}"
        );
    }

    #[test]
    fn numbers_are_written_as_ecmascript_writes_them() {
        for (x, text) in [
            (3.0, "3"),
            (-0.0, "0"),
            (12.5, "12.5"),
            ((2.0 / 3.0 * 1000.0_f64).round() / 1000.0, "0.667"),
            (0.000001, "0.000001"),
            (1e-7, "1e-7"),
            (-2.5e-8, "-2.5e-8"),
            (1e21, "1e+21"),
            (1.5e22, "1.5e+22"),
            (123456789012345680000.0, "123456789012345680000"),
            (f64::NAN, "null"),
        ] {
            assert_eq!(js_number(x), text, "{x:e}");
        }
    }

    #[test]
    fn components_are_encoded_as_encode_uri_component_does() {
        assert_eq!(encode_component("[[1,2.5]]"), "%5B%5B1%2C2.5%5D%5D");
        assert_eq!(
            encode_component("task-1 a_b.c!~*'()"),
            "task-1%20a_b.c!~*'()"
        );
    }
}

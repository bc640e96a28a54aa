//! The API's own defences, checked before any handler runs:
//!
//! - **Host**: an IP literal (with any port), `localhost`, or a name given with
//!   `--allow-host`. A DNS-rebinding page reaches us under its own host name, which is
//!   none of these.
//! - **Origin**, when a browser sends one: it must be the page's own (the same host and
//!   port as the request's `Host`). A page on another origin gets 403; `null` too.
//! - **State-changing requests** (every POST) must say `Content-Type: application/json`:
//!   a cross-origin form or a `text/plain` fetch cannot, without a CORS preflight that
//!   this server never grants.
//! - **The token**, when one is in force: `Authorization: Bearer <token>` (the scheme in
//!   any case, the token compared in constant time) on every request but the page and
//!   `GET`/`HEAD /api/status`.

use axum::http::{HeaderMap, Method, StatusCode};

use super::ApiError;

/// Which `Host` names are ours, besides IP literals and `localhost`.
#[derive(Debug, Clone, Default)]
pub struct HostPolicy {
    /// Lower case, without a port (`--allow-host wing-rig.lab`).
    pub names: Vec<String>,
}

impl HostPolicy {
    pub fn new(names: &[String]) -> HostPolicy {
        HostPolicy { names: names.iter().map(|n| n.to_ascii_lowercase()).collect() }
    }

    fn allows(&self, host: &str) -> bool {
        let name = host_name(host);
        name == "localhost"
            || name.parse::<std::net::Ipv4Addr>().is_ok()
            || (name.starts_with('[')
                && name.ends_with(']')
                && name[1..name.len() - 1].parse::<std::net::Ipv6Addr>().is_ok())
            || self.names.contains(&name)
    }
}

/// `host[:port]` without the port, lower case (`[::1]:8080` -> `[::1]`), as RFC 9110
/// writes it (`uri-host [ ":" port ]`, port digits only); anything else (`[::1]evil`,
/// `host:80x`) is returned whole, so that it matches no allowed name.
fn host_name(host: &str) -> String {
    let host = host.trim().to_ascii_lowercase();
    let port_ok = |p: &str| p.chars().all(|c| c.is_ascii_digit());
    if host.starts_with('[') {
        return match host.find(']') {
            Some(end) => match &host[end + 1..] {
                "" => host[..=end].to_string(),
                rest if rest.strip_prefix(':').is_some_and(port_ok) => host[..=end].to_string(),
                _ => host,
            },
            None => host,
        };
    }
    match host.rsplit_once(':') {
        Some((name, port)) if port_ok(port) && !name.contains(':') => name.to_string(),
        _ => host,
    }
}

/// RFC 9112 3.2: a request with more than one Host header is answered 400 (which of
/// them a proxy and this server each read could differ). Origin likewise.
fn single(headers: &HeaderMap, name: &str) -> Result<(), ApiError> {
    if headers.get_all(name).iter().count() > 1 {
        return Err(ApiError(
            StatusCode::BAD_REQUEST,
            format!("the request has more than one {name} header: send exactly one"),
        ));
    }
    Ok(())
}

fn forbidden(text: String) -> ApiError {
    ApiError(StatusCode::FORBIDDEN, text)
}

/// Host, Origin and the content type; the token separately (`token_ok`).
pub fn check(policy: &HostPolicy, method: &Method, headers: &HeaderMap) -> Result<(), ApiError> {
    let header = |name: &str| headers.get(name).map(|v| v.to_str().unwrap_or("\u{fffd}"));
    single(headers, "host")?;
    single(headers, "origin")?;
    let Some(host) = header("host") else {
        return Err(ApiError(StatusCode::BAD_REQUEST, "the request has no Host header (HTTP/1.1 requires one)".into()));
    };
    if !policy.allows(host) {
        return Err(forbidden(format!(
            "Host {host:?} is not this server: use its IP address or localhost, or start it with --allow-host {}",
            host_name(host)
        )));
    }
    check_origin(headers, host)?;
    if method == Method::POST {
        let json = header("content-type")
            .and_then(|v| v.split(';').next())
            .is_some_and(|t| t.trim().eq_ignore_ascii_case("application/json"));
        if !json {
            return Err(ApiError(
                StatusCode::UNSUPPORTED_MEDIA_TYPE,
                "a POST needs `Content-Type: application/json` (a body of {} where the request takes no value), so that no page on another origin can send it".into(),
            ));
        }
    }
    Ok(())
}

/// A browser's request from a page of another origin is refused.
fn check_origin(headers: &HeaderMap, host: &str) -> Result<(), ApiError> {
    let Some(origin) = headers.get("origin").map(|v| v.to_str().unwrap_or("\u{fffd}")) else { return Ok(()) };
    let own = origin
        .strip_prefix("http://")
        .or_else(|| origin.strip_prefix("https://"))
        .is_some_and(|rest| rest.eq_ignore_ascii_case(host.trim()));
    if own {
        return Ok(());
    }
    Err(forbidden(format!(
        "Origin {origin:?} is not this server's own (http://{host}): pages on other origins may not use this API"
    )))
}

/// `POST /api/estop` is never blocked by what a rig script gets wrong: any Host, any
/// content type (LabVIEW and MATLAB send form types by default), no token. Only a page
/// of another origin is refused, as everywhere. A stop can do no harm that a token
/// would prevent; the cost, that anyone who reaches the port can stop the wing, is
/// stated in the README.
pub fn check_stop(headers: &HeaderMap) -> Result<(), ApiError> {
    // Two Origins could hide another page's behind ours: refused, as everywhere.
    single(headers, "origin")?;
    let host = headers.get("host").map(|v| v.to_str().unwrap_or("\u{fffd}")).unwrap_or("");
    check_origin(headers, host)
}

/// Whether the request carries the token: `Authorization: Bearer <token>`, the scheme
/// in any case, the token compared in constant time.
pub fn token_ok(headers: &HeaderMap, token: &str) -> bool {
    let Some(value) = headers.get("authorization").and_then(|v| v.to_str().ok()) else { return false };
    let Some((scheme, given)) = value.trim().split_once(' ') else { return false };
    scheme.eq_ignore_ascii_case("bearer") && constant_time_eq(given.trim().as_bytes(), token.as_bytes())
}

/// Equal slices, in a time that depends on their lengths only.
fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    let mut diff = a.len() ^ b.len();
    for i in 0..a.len().max(b.len()) {
        let x = a.get(i).copied().unwrap_or(0);
        let y = b.get(i).copied().unwrap_or(0xFF);
        diff |= usize::from(x ^ y);
    }
    diff == 0
}

#[cfg(test)]
mod tests {
    use super::*;
    use axum::http::HeaderValue;

    fn headers(pairs: &[(&'static str, &str)]) -> HeaderMap {
        let mut h = HeaderMap::new();
        for (k, v) in pairs {
            h.insert(*k, HeaderValue::from_str(v).unwrap());
        }
        h
    }

    #[test]
    fn hosts_that_are_ours_and_names_that_are_not() {
        let p = HostPolicy::new(&["Wing-Rig.lab".into()]);
        for ok in
            ["127.0.0.1:8080", "10.0.0.7", "localhost:8080", "[::1]:8080", "[::1]", "wing-rig.lab:8080", "LOCALHOST"]
        {
            assert!(p.allows(ok), "{ok}");
        }
        for bad in [
            "attacker.example:8080",
            "127.0.0.1.nip.io:8080",
            "[evil]:80",
            "localhost.evil:8080",
            "",
            // RFC 9110: after an IPv6 literal only ":port"; a port is digits.
            "[::1]evil.example",
            "[::1]:80x",
            "127.0.0.1:80:80",
            "::1",
        ] {
            assert!(!p.allows(bad), "{bad}");
        }
    }

    #[test]
    fn a_second_host_or_origin_header_is_refused() {
        let mut h = headers(&[("host", "127.0.0.1:8080")]);
        h.append("host", HeaderValue::from_static("attacker.example"));
        let e = check(&HostPolicy::default(), &Method::GET, &h).unwrap_err();
        assert_eq!(e.0, StatusCode::BAD_REQUEST, "{}", e.1);
        assert!(e.1.contains("more than one host header"), "{}", e.1);
        let mut h = headers(&[("host", "127.0.0.1:8080"), ("origin", "http://127.0.0.1:8080")]);
        h.append("origin", HeaderValue::from_static("http://attacker.example"));
        assert_eq!(check(&HostPolicy::default(), &Method::GET, &h).unwrap_err().0, StatusCode::BAD_REQUEST);
        assert_eq!(check_stop(&h).unwrap_err().0, StatusCode::BAD_REQUEST);
    }

    #[test]
    fn origin_must_be_the_pages_own_and_posts_must_be_json() {
        let p = HostPolicy::default();
        let get = Method::GET;
        let post = Method::POST;
        assert!(check(&p, &get, &headers(&[("host", "127.0.0.1:8080")])).is_ok());
        assert_eq!(check(&p, &get, &headers(&[])).unwrap_err().0, StatusCode::BAD_REQUEST);
        let e = check(&p, &get, &headers(&[("host", "evil.example:8080")])).unwrap_err();
        assert_eq!(e.0, StatusCode::FORBIDDEN);
        assert!(e.1.contains("--allow-host evil.example"), "{}", e.1);
        let same =
            [("host", "127.0.0.1:8080"), ("origin", "http://127.0.0.1:8080"), ("content-type", "application/json")];
        assert!(check(&p, &post, &headers(&same)).is_ok());
        for origin in ["http://evil.example", "null", "http://127.0.0.1:9999", "file://"] {
            let h = [("host", "127.0.0.1:8080"), ("origin", origin), ("content-type", "application/json")];
            assert_eq!(check(&p, &post, &headers(&h)).unwrap_err().0, StatusCode::FORBIDDEN, "{origin}");
        }
        for ct in [None, Some("text/plain"), Some("application/x-www-form-urlencoded"), Some("multipart/form-data")] {
            let mut h = vec![("host", "127.0.0.1:8080")];
            if let Some(ct) = ct {
                h.push(("content-type", ct));
            }
            assert_eq!(check(&p, &post, &headers(&h)).unwrap_err().0, StatusCode::UNSUPPORTED_MEDIA_TYPE, "{ct:?}");
        }
        let charset = [("host", "localhost:1"), ("content-type", "Application/JSON; charset=utf-8")];
        assert!(check(&p, &post, &headers(&charset)).is_ok());
    }

    #[test]
    fn bearer_scheme_in_any_case_and_the_exact_token() {
        let t = "0123456789abcdef";
        assert!(token_ok(&headers(&[("authorization", "Bearer 0123456789abcdef")]), t));
        assert!(token_ok(&headers(&[("authorization", "bearer 0123456789abcdef")]), t));
        assert!(token_ok(&headers(&[("authorization", "BEARER  0123456789abcdef ")]), t));
        for bad in
            ["Bearer 0123456789abcde", "Bearer 0123456789abcdefg", "Basic 0123456789abcdef", "0123456789abcdef", ""]
        {
            assert!(!token_ok(&headers(&[("authorization", bad)]), t), "{bad}");
        }
        assert!(!token_ok(&HeaderMap::new(), t));
        assert!(constant_time_eq(b"", b""));
        assert!(!constant_time_eq(b"a", b""));
    }
}

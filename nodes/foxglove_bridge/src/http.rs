//! The HTTP side of the bridge's one port, without I/O: parse a request head, tell a WebSocket
//! upgrade from a page request, and answer page requests with the viewer's files (served by
//! the bridge itself: no CDN, nothing fetched from elsewhere).

/// Largest request head accepted, bytes.
pub const MAX_HEAD_LEN: usize = 16 * 1024;

/// The viewer page.
pub const INDEX_HTML: &str = include_str!("../web/index.html");
/// The viewer's script: a Foxglove-protocol client, CDR decoders and a WebGL point renderer.
pub const VIEWER_JS: &str = include_str!("../web/viewer.js");

/// A parsed request head.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RequestHead {
    /// `GET`, `HEAD`, …
    pub method: String,
    /// the path without the query
    pub path: String,
    /// header names lower-cased, values trimmed, in order
    pub headers: Vec<(String, String)>,
}

impl RequestHead {
    /// The first value of a header (name in lower case).
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers.iter().find(|(k, _)| k == name).map(|(_, v)| v.as_str())
    }

    /// Whether this asks for a WebSocket (`Upgrade: websocket`, `Connection: … upgrade …`).
    pub fn is_websocket_upgrade(&self) -> bool {
        let upgrade = self.header("upgrade").is_some_and(|v| v.eq_ignore_ascii_case("websocket"));
        let connection = self
            .header("connection")
            .is_some_and(|v| v.split(',').any(|t| t.trim().eq_ignore_ascii_case("upgrade")));
        upgrade && connection
    }
}

/// Why a request head was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum HeadError {
    /// no blank line within [`MAX_HEAD_LEN`] bytes
    #[error("request head longer than {MAX_HEAD_LEN} bytes")]
    TooLong,
    /// not `METHOD PATH HTTP/1.x`, or a header line without a colon, or not UTF-8
    #[error("malformed request: {0}")]
    Malformed(&'static str),
}

/// Length of the head (up to and including the blank line) if `buf` holds all of it.
pub fn head_len(buf: &[u8]) -> Result<Option<usize>, HeadError> {
    match buf.windows(4).position(|w| w == b"\r\n\r\n") {
        Some(p) => Ok(Some(p + 4)),
        None if buf.len() >= MAX_HEAD_LEN => Err(HeadError::TooLong),
        None => Ok(None),
    }
}

/// Parse a complete head (what [`head_len`] delimited).
pub fn parse_head(head: &[u8]) -> Result<RequestHead, HeadError> {
    let text = std::str::from_utf8(head).map_err(|_| HeadError::Malformed("not UTF-8"))?;
    let mut lines = text.split("\r\n");
    let request_line = lines.next().ok_or(HeadError::Malformed("empty"))?;
    let mut parts = request_line.split(' ');
    let (Some(method), Some(target), Some(version), None) =
        (parts.next(), parts.next(), parts.next(), parts.next())
    else {
        return Err(HeadError::Malformed("request line is not METHOD TARGET VERSION"));
    };
    if !version.starts_with("HTTP/1.") || method.is_empty() || !target.starts_with('/') {
        return Err(HeadError::Malformed("request line is not METHOD /PATH HTTP/1.x"));
    }
    let path = target.split(['?', '#']).next().unwrap_or("/").to_owned();
    let mut headers = Vec::new();
    for line in lines.take_while(|l| !l.is_empty()) {
        let (k, v) = line.split_once(':').ok_or(HeadError::Malformed("header line without ':'"))?;
        headers.push((k.trim().to_ascii_lowercase(), v.trim().to_owned()));
    }
    Ok(RequestHead { method: method.to_owned(), path, headers })
}

/// The full response (head and body) to a page request.
pub fn respond(req: &RequestHead) -> Vec<u8> {
    let (status, content_type, body): (&str, &str, &[u8]) = match (req.method.as_str(), req.path.as_str()) {
        ("GET" | "HEAD", "/" | "/index.html") => {
            ("200 OK", "text/html; charset=utf-8", INDEX_HTML.as_bytes())
        }
        ("GET" | "HEAD", "/viewer.js") => ("200 OK", "text/javascript; charset=utf-8", VIEWER_JS.as_bytes()),
        ("GET" | "HEAD", _) => ("404 Not Found", "text/plain; charset=utf-8", b"not found\n"),
        _ => ("405 Method Not Allowed", "text/plain; charset=utf-8", b"only GET and HEAD\n"),
    };
    response(status, content_type, if req.method == "HEAD" { &[] } else { body }, body.len())
}

/// A `400` for a head that did not parse.
pub fn bad_request(e: &HeadError) -> Vec<u8> {
    let body = format!("{e}\n");
    response("400 Bad Request", "text/plain; charset=utf-8", body.as_bytes(), body.len())
}

fn response(status: &str, content_type: &str, body: &[u8], content_length: usize) -> Vec<u8> {
    let mut out = format!(
        "HTTP/1.1 {status}\r\nContent-Type: {content_type}\r\nContent-Length: {content_length}\r\n\
         Cache-Control: no-store\r\nX-Content-Type-Options: nosniff\r\nConnection: close\r\n\r\n"
    )
    .into_bytes();
    out.extend_from_slice(body);
    out
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn a_websocket_upgrade_is_told_from_a_page_request() {
        let raw =
            b"GET /?x=1 HTTP/1.1\r\nHost: a\r\nUpgrade: WebSocket\r\nConnection: keep-alive, Upgrade\r\n\
                    Sec-WebSocket-Protocol: foxglove.websocket.v1\r\n\r\nextra";
        let n = head_len(raw).unwrap().unwrap();
        assert_eq!(&raw[n..], b"extra");
        let h = parse_head(&raw[..n]).unwrap();
        assert_eq!(h.path, "/");
        assert!(h.is_websocket_upgrade());
        assert_eq!(h.header("sec-websocket-protocol"), Some("foxglove.websocket.v1"));
        let page = parse_head(b"GET /viewer.js HTTP/1.1\r\nHost: a\r\n\r\n").unwrap();
        assert!(!page.is_websocket_upgrade());
        let r = String::from_utf8(respond(&page)).unwrap();
        assert!(r.starts_with("HTTP/1.1 200 OK\r\n") && r.contains("text/javascript"));
        assert!(r.ends_with(VIEWER_JS));
    }

    #[test]
    fn bad_heads_are_refused_with_a_reason() {
        assert_eq!(head_len(b"GET / HTTP/1.1\r\n").unwrap(), None);
        assert_eq!(head_len(&vec![b'a'; MAX_HEAD_LEN]), Err(HeadError::TooLong));
        assert!(parse_head(b"GET\r\n\r\n").is_err());
        assert!(parse_head(b"GET / HTTP/1.1\r\nno colon\r\n\r\n").is_err());
        assert!(parse_head(b"GET http://x/ HTTP/1.1\r\n\r\n").is_err());
        let h = parse_head(b"POST / HTTP/1.1\r\n\r\n").unwrap();
        assert!(String::from_utf8(respond(&h)).unwrap().starts_with("HTTP/1.1 405"));
        let h = parse_head(b"GET /etc/passwd HTTP/1.1\r\n\r\n").unwrap();
        assert!(String::from_utf8(respond(&h)).unwrap().starts_with("HTTP/1.1 404"));
    }
}

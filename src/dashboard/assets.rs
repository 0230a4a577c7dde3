//! The dashboard's static files, embedded in the binary (no CDN, works offline). One HTML shell
//! serves every page; the script picks the page from the path.

/// A file the server answers with.
#[derive(Debug, Clone, Copy)]
pub struct Asset {
    pub content_type: &'static str,
    pub body: &'static str,
}

pub const SHELL: Asset =
    Asset { content_type: "text/html; charset=utf-8", body: include_str!("web/index.html") };
pub const SCRIPT: Asset =
    Asset { content_type: "text/javascript; charset=utf-8", body: include_str!("web/app.js") };
pub const STYLE: Asset =
    Asset { content_type: "text/css; charset=utf-8", body: include_str!("web/app.css") };

/// Scripts and styles only from the server itself, no inline script, no framing.
pub const CONTENT_SECURITY_POLICY: &str = "default-src 'none'; script-src 'self'; \
    style-src 'self' 'unsafe-inline'; img-src 'self' data:; connect-src 'self'; \
    form-action 'self'; base-uri 'none'; frame-ancestors 'none'";

//! Zenoh endpoints as written in a config or on a command line, checked before Zenoh sees
//! them, so that a mistake is named plainly.

use thiserror::Error;

/// Why a Zenoh endpoint is refused.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum EndpointError {
    /// No `/` between protocol and address.
    #[error("an endpoint is <protocol>/<address>, like tcp/127.0.0.1:7447")]
    NoProtocol,
    /// A TCP, TLS or QUIC address without `:port`.
    #[error("the address needs a :port")]
    NoPort,
    /// A port that is not a u16.
    #[error("port {0:?} is not a number in 0..=65535")]
    BadPort(String),
    /// A Unix socket endpoint without a path.
    #[error("a unixsock-stream endpoint needs a socket path")]
    NoSocketPath,
    /// A protocol this build of Zenoh does not have.
    #[error(
        "protocol {0:?} is not built in: use tcp or unixsock-stream, or tls or quic in a build with the `tls` feature (the default)"
    )]
    UnknownProtocol(String),
    /// TLS or QUIC in a build without the `tls` feature.
    #[error(
        "protocol {0:?} is not in this build: it was built without the `tls` feature (rebuild with `--features tls`, or use tcp or unixsock-stream)"
    )]
    NotBuilt(String),
}

/// Checks a Zenoh endpoint as this workspace's Zenoh is built: `<protocol>/<address>`, with a
/// port for TCP, TLS and QUIC (TLS and QUIC only with the `tls` feature).
pub fn check_endpoint(e: &str) -> Result<(), EndpointError> {
    let (proto, addr) = e.split_once('/').ok_or(EndpointError::NoProtocol)?;
    match proto {
        "tls" | "quic" if !cfg!(feature = "tls") => Err(EndpointError::NotBuilt(proto.to_string())),
        "tcp" | "tls" | "quic" => {
            let addr = addr.split('#').next().unwrap_or(addr);
            let (_, port) = addr.rsplit_once(':').ok_or(EndpointError::NoPort)?;
            port.parse::<u16>()
                .map(|_| ())
                .map_err(|_| EndpointError::BadPort(port.to_string()))
        }
        "unixsock-stream" => {
            if addr.is_empty() {
                Err(EndpointError::NoSocketPath)
            } else {
                Ok(())
            }
        }
        other => Err(EndpointError::UnknownProtocol(other.to_string())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoints_are_refused_with_the_reason() {
        let tls = |p: &str| {
            if cfg!(feature = "tls") {
                Ok(())
            } else {
                Err(EndpointError::NotBuilt(p.into()))
            }
        };
        for (e, want) in [
            ("tcp/127.0.0.1:7447", Ok(())),
            ("tls/host:1#iface=lo", tls("tls")),
            ("quic/10.0.0.1:7447", tls("quic")),
            ("unixsock-stream/tmp/z.sock", Ok(())),
            ("127.0.0.1:7447", Err(EndpointError::NoProtocol)),
            ("tcp/127.0.0.1", Err(EndpointError::NoPort)),
            ("tcp/h:99999", Err(EndpointError::BadPort("99999".into()))),
            ("unixsock-stream/", Err(EndpointError::NoSocketPath)),
            (
                "udp/1.2.3.4:5",
                Err(EndpointError::UnknownProtocol("udp".into())),
            ),
        ] {
            assert_eq!(check_endpoint(e), want, "{e}");
        }
        assert_eq!(
            EndpointError::BadPort("x".into()).to_string(),
            "port \"x\" is not a number in 0..=65535"
        );
    }
}

//! Connection strings: `udpin:`, `udpout:`, `tcpin:`, `tcpout:` and
//! `serial:PATH:BAUD`, parsed into an [`EndpointSpec`] and printed back.

use std::fmt;
use std::io;
use std::str::FromStr;

/// A network address as written in a connection string: a host name or IP
/// literal (IPv6 without its brackets) and a port. Names are resolved when
/// the endpoint is opened, so a ground station's name that resolves later
/// still works.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct HostPort {
    pub host: String,
    pub port: u16,
}

impl fmt::Display for HostPort {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.host.contains(':') {
            write!(f, "[{}]:{}", self.host, self.port)
        } else {
            write!(f, "{}:{}", self.host, self.port)
        }
    }
}

/// Where and how to talk MAVLink, parsed from a connection string. The same
/// strings as rust-mavlink, MAVProxy and mavlink-server use, so a config can
/// be copied between them; [`Display`](fmt::Display) gives the string back.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum EndpointSpec {
    /// `udpin:HOST:PORT`: listen on a UDP port; replies go to the sender of
    /// the latest accepted frame, nothing is sent before the first.
    /// Port 0 binds a free port ([`LinkHandle::local_addr`](super::LinkHandle::local_addr) tells which).
    UdpIn(HostPort),
    /// `udpout:HOST:PORT`: send to a UDP address (a ground station) from a
    /// free local port, and receive its replies.
    UdpOut(HostPort),
    /// `tcpin:HOST:PORT`: a TCP server; one client at a time, a newer client
    /// replaces the current one (a restarted ground station reconnects
    /// before its old connection has timed out). Port 0 as for `udpin`.
    TcpIn(HostPort),
    /// `tcpout:HOST:PORT`: a TCP client (e.g. to SITL on 5760).
    TcpOut(HostPort),
    /// `serial:PATH:BAUD`: a serial port, 8N1 without flow control.
    Serial { path: String, baud: u32 },
}

/// Why a connection string was refused: the string itself and what is wrong
/// with it, so a config error names the offending value.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("MAVLink endpoint {spec:?}: {problem}")]
pub struct SpecError {
    pub spec: String,
    pub problem: SpecProblem,
}

/// What is wrong with a connection string.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SpecProblem {
    #[error("no scheme; expected udpin:, udpout:, tcpin:, tcpout: or serial:")]
    MissingScheme,
    #[error("unknown scheme {0:?}; expected udpin, udpout, tcpin, tcpout or serial")]
    UnknownScheme(String),
    #[error("{0:?} is not HOST:PORT")]
    NotHostPort(String),
    #[error("the host is empty")]
    EmptyHost,
    #[error("IPv6 address {0:?} needs brackets, as in [::1]:14550")]
    UnbracketedIpv6(String),
    #[error("port {0:?} is not a number from 0 to 65535")]
    BadPort(String),
    #[error("port 0 means \"any free port\", which only a listener (udpin, tcpin) can use")]
    ZeroPortToConnect,
    #[error("a serial endpoint is serial:PATH:BAUD (e.g. serial:/dev/ttyAMA0:921600)")]
    MissingBaud,
    #[error("the serial device path is empty")]
    EmptyPath,
    #[error("baud rate {0:?} is not a whole number above 0")]
    BadBaud(String),
}

impl EndpointSpec {
    /// Parses a connection string (see the variants for the forms).
    pub fn parse(spec: &str) -> Result<Self, SpecError> {
        let err = |problem| SpecError {
            spec: spec.to_string(),
            problem,
        };
        let (scheme, rest) = spec
            .split_once(':')
            .ok_or_else(|| err(SpecProblem::MissingScheme))?;
        let host_port = |listener: bool| -> Result<HostPort, SpecError> {
            let hp = parse_host_port(rest).map_err(err)?;
            if hp.port == 0 && !listener {
                return Err(err(SpecProblem::ZeroPortToConnect));
            }
            Ok(hp)
        };
        match scheme {
            "udpin" => Ok(Self::UdpIn(host_port(true)?)),
            "udpout" => Ok(Self::UdpOut(host_port(false)?)),
            "tcpin" => Ok(Self::TcpIn(host_port(true)?)),
            "tcpout" => Ok(Self::TcpOut(host_port(false)?)),
            "serial" => {
                let (path, baud) = rest
                    .rsplit_once(':')
                    .ok_or_else(|| err(SpecProblem::MissingBaud))?;
                if path.is_empty() {
                    return Err(err(SpecProblem::EmptyPath));
                }
                let baud = match baud.parse::<u32>() {
                    Ok(b) if b > 0 => b,
                    _ => return Err(err(SpecProblem::BadBaud(baud.to_string()))),
                };
                Ok(Self::Serial {
                    path: path.to_string(),
                    baud,
                })
            }
            other => Err(err(SpecProblem::UnknownScheme(other.to_string()))),
        }
    }

    /// The scheme: `udpin`, `udpout`, `tcpin`, `tcpout` or `serial`.
    pub fn scheme(&self) -> &'static str {
        match self {
            Self::UdpIn(_) => "udpin",
            Self::UdpOut(_) => "udpout",
            Self::TcpIn(_) => "tcpin",
            Self::TcpOut(_) => "tcpout",
            Self::Serial { .. } => "serial",
        }
    }

    /// Whether this endpoint waits for its peer (`udpin`, `tcpin`) rather
    /// than reaching out.
    pub fn is_listener(&self) -> bool {
        matches!(self, Self::UdpIn(_) | Self::TcpIn(_))
    }

    /// Binds a `udpin` address now (so a bad address fails early and port 0
    /// becomes a known port). `None` for any other kind. Shared with the
    /// fake autopilot's endpoint.
    pub fn bind_udp(&self) -> Option<io::Result<std::net::UdpSocket>> {
        match self {
            Self::UdpIn(hp) => Some(std::net::UdpSocket::bind(hp.to_string())),
            _ => None,
        }
    }

    /// Binds a `tcpin` address now; `None` for any other kind.
    pub fn bind_tcp(&self) -> Option<io::Result<std::net::TcpListener>> {
        match self {
            Self::TcpIn(hp) => Some(std::net::TcpListener::bind(hp.to_string())),
            _ => None,
        }
    }
}

fn parse_host_port(s: &str) -> Result<HostPort, SpecProblem> {
    let (host, port) = if let Some(rest) = s.strip_prefix('[') {
        let (host, after) = rest
            .split_once(']')
            .ok_or_else(|| SpecProblem::NotHostPort(s.to_string()))?;
        let port = after
            .strip_prefix(':')
            .ok_or_else(|| SpecProblem::NotHostPort(s.to_string()))?;
        (host, port)
    } else {
        let (host, port) = s
            .rsplit_once(':')
            .ok_or_else(|| SpecProblem::NotHostPort(s.to_string()))?;
        if host.contains(':') {
            return Err(SpecProblem::UnbracketedIpv6(host.to_string()));
        }
        (host, port)
    };
    if host.is_empty() {
        return Err(SpecProblem::EmptyHost);
    }
    let port = port
        .parse::<u16>()
        .map_err(|_| SpecProblem::BadPort(port.to_string()))?;
    Ok(HostPort {
        host: host.to_string(),
        port,
    })
}

impl FromStr for EndpointSpec {
    type Err = SpecError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::parse(s)
    }
}

impl fmt::Display for EndpointSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::UdpIn(hp) | Self::UdpOut(hp) | Self::TcpIn(hp) | Self::TcpOut(hp) => {
                write!(f, "{}:{hp}", self.scheme())
            }
            Self::Serial { path, baud } => write!(f, "serial:{path}:{baud}"),
        }
    }
}

impl serde::Serialize for EndpointSpec {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

impl<'de> serde::Deserialize<'de> for EndpointSpec {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        Self::parse(&s).map_err(serde::de::Error::custom)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn specs_parse_and_print_back() {
        for s in [
            "udpin:0.0.0.0:14550",
            "udpout:192.168.1.10:14550",
            "tcpin:127.0.0.1:0",
            "tcpout:localhost:5760",
            "udpout:[::1]:14550",
            "serial:/dev/ttyAMA0:921600",
            "serial:/dev/serial/by-id/usb-Hex_ProfiCNC_CubeOrange:57600",
        ] {
            let spec: EndpointSpec = s.parse().unwrap();
            assert_eq!(spec.to_string(), s);
        }
        assert_eq!(
            EndpointSpec::parse("serial:/dev/ttyAMA0:921600").unwrap(),
            EndpointSpec::Serial {
                path: "/dev/ttyAMA0".into(),
                baud: 921_600
            }
        );
        assert!(
            EndpointSpec::parse("tcpin:0.0.0.0:5760")
                .unwrap()
                .is_listener()
        );
        assert!(
            !EndpointSpec::parse("udpout:1.2.3.4:5")
                .unwrap()
                .is_listener()
        );
    }

    #[test]
    fn bad_specs_say_what_is_wrong() {
        let problem = |s: &str| {
            let e = EndpointSpec::parse(s).unwrap_err();
            assert_eq!(e.spec, s);
            assert!(e.to_string().contains(s), "{e}");
            e.problem
        };
        assert_eq!(problem("nothing"), SpecProblem::MissingScheme);
        assert_eq!(
            problem("bogus:1.2.3.4:5"),
            SpecProblem::UnknownScheme("bogus".into())
        );
        assert_eq!(
            problem("udpin:not-an-address"),
            SpecProblem::NotHostPort("not-an-address".into())
        );
        assert_eq!(problem("udpin::14550"), SpecProblem::EmptyHost);
        assert_eq!(
            problem("udpout:1.2.3.4:99999"),
            SpecProblem::BadPort("99999".into())
        );
        assert_eq!(
            problem("udpout:::1:14550"),
            SpecProblem::UnbracketedIpv6("::1".into())
        );
        assert_eq!(problem("tcpout:1.2.3.4:0"), SpecProblem::ZeroPortToConnect);
        assert_eq!(problem("serial:/dev/ttyS0"), SpecProblem::MissingBaud);
        assert_eq!(problem("serial:ttyS0"), SpecProblem::MissingBaud);
        assert_eq!(problem("serial::57600"), SpecProblem::EmptyPath);
        assert_eq!(
            problem("serial:/dev/ttyS0:fast"),
            SpecProblem::BadBaud("fast".into())
        );
        assert_eq!(
            problem("serial:/dev/ttyS0:0"),
            SpecProblem::BadBaud("0".into())
        );
    }

    #[test]
    fn specs_deserialise_from_config_strings() {
        #[derive(serde::Deserialize)]
        struct C {
            endpoints: Vec<EndpointSpec>,
        }
        let c: C = toml::from_str(
            r#"endpoints = ["udpout:127.0.0.1:14550", "serial:/dev/ttyAMA0:921600"]"#,
        )
        .unwrap();
        assert_eq!(c.endpoints.len(), 2);
        let e = toml::from_str::<C>(r#"endpoints = ["udp:127.0.0.1:14550"]"#)
            .err()
            .unwrap();
        assert!(e.to_string().contains("unknown scheme \"udp\""), "{e}");
    }
}

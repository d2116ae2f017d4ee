//! `murmur certs`: a certificate authority and one certificate per process of a swarm that
//! spans hosts, for `--zenoh-tls DIR` (SECURITY.md). Every process's certificate carries its
//! name in the run as its common name (`world`, `agent-0` … `agent-N-1`), which is what the
//! world's access control knows a robot by; the world's certificate also names the hosts and
//! addresses agents reach it at, which they check. The CA's private key is used here and never
//! written: a lost or leaked directory is replaced by running this again, not patched.

use crate::BadInput;
use anyhow::{Context, Result};
use murmur_protocol::zenoh_link::{WORLD_CERT_NAME, agent_cert_name};
use rcgen::{
    BasicConstraints, CertificateParams, DistinguishedName, DnType, ExtendedKeyUsagePurpose, IsCa,
    Issuer, KeyPair, KeyUsagePurpose,
};
use std::path::{Path, PathBuf};

#[derive(clap::Args, Debug)]
pub struct CertsArgs {
    /// Directory to write ca.pem, world.pem / world.key and agent-I.pem / agent-I.key into
    /// (created; existing files of those names are replaced).
    #[arg(long)]
    pub out: PathBuf,
    /// Agents of the swarm: certificates agent-0 … agent-(N-1).
    #[arg(long)]
    pub agents: usize,
    /// A host name or address agents reach the world at (repeatable), e.g. 198.18.0.1 or
    /// world.lab; localhost, 127.0.0.1 and ::1 are always included.
    #[arg(long = "world-host", value_name = "HOST")]
    pub world_host: Vec<String>,
}

/// What one process gets: its certificate (PEM) and private key (PKCS#8 PEM).
pub struct Issued {
    pub name: String,
    pub cert_pem: String,
    pub key_pem: String,
}

/// The CA certificate and every process's [`Issued`], in memory: world first, then agents.
pub fn issue(agents: usize, world_hosts: &[String]) -> Result<(String, Vec<Issued>), rcgen::Error> {
    let ca_key = KeyPair::generate()?;
    let mut ca = CertificateParams::new(Vec::<String>::new())?;
    ca.distinguished_name = DistinguishedName::new();
    ca.distinguished_name
        .push(DnType::CommonName, "murmur swarm CA");
    ca.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
    ca.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
    let ca_cert = ca.self_signed(&ca_key)?;
    let issuer = Issuer::new(ca, &ca_key);
    let mut hosts: Vec<String> = ["localhost", "127.0.0.1", "::1"]
        .iter()
        .map(|h| h.to_string())
        .collect();
    for h in world_hosts {
        if !hosts.contains(h) {
            hosts.push(h.clone());
        }
    }
    let mut out = Vec::with_capacity(agents + 1);
    // The world only accepts connections; an agent only makes them. With one purpose each, an
    // agent's certificate cannot serve as a world's (rustls checks the purpose), so a robot
    // cannot pose as the world to its peers.
    let mut leaf = |name: String, sans: Vec<String>, purpose| -> Result<(), rcgen::Error> {
        let key = KeyPair::generate()?;
        let mut p = CertificateParams::new(sans)?;
        p.distinguished_name = DistinguishedName::new();
        p.distinguished_name.push(DnType::CommonName, name.as_str());
        p.is_ca = IsCa::ExplicitNoCa;
        p.key_usages = vec![KeyUsagePurpose::DigitalSignature];
        p.extended_key_usages = vec![purpose];
        let cert = p.signed_by(&key, &issuer)?;
        out.push(Issued {
            name,
            cert_pem: cert.pem(),
            key_pem: key.serialize_pem(),
        });
        Ok(())
    };
    leaf(
        WORLD_CERT_NAME.to_string(),
        hosts,
        ExtendedKeyUsagePurpose::ServerAuth,
    )?;
    for i in 0..agents as u32 {
        let name = agent_cert_name(i);
        leaf(
            name.clone(),
            vec![name],
            ExtendedKeyUsagePurpose::ClientAuth,
        )?;
    }
    Ok((ca_cert.pem(), out))
}

fn write_private(path: &Path, text: &str) -> Result<()> {
    use std::io::Write;
    use std::os::unix::fs::OpenOptionsExt;
    let _ = std::fs::remove_file(path);
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(path)
        .with_context(|| format!("writing {}", path.display()))?;
    f.write_all(text.as_bytes())
        .with_context(|| format!("writing {}", path.display()))
}

pub fn certs(a: CertsArgs) -> Result<()> {
    if a.agents == 0 || a.agents > murmur_protocol::MAX_AGENTS {
        return Err(BadInput(format!(
            "--agents = {}: must be 1..={}",
            a.agents,
            murmur_protocol::MAX_AGENTS
        ))
        .into());
    }
    for h in &a.world_host {
        let ok = h.parse::<std::net::IpAddr>().is_ok()
            || (!h.is_empty()
                && h.len() <= 253
                && h.chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '.'));
        if !ok {
            return Err(BadInput(format!(
                "--world-host = {h:?}: expected an IP address or a DNS name"
            ))
            .into());
        }
    }
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let (ca, issued) = issue(a.agents, &a.world_host).context("making certificates")?;
    std::fs::write(a.out.join("ca.pem"), ca)
        .with_context(|| format!("writing {}", a.out.join("ca.pem").display()))?;
    for i in &issued {
        std::fs::write(a.out.join(format!("{}.pem", i.name)), &i.cert_pem)
            .with_context(|| format!("writing {}.pem", i.name))?;
        write_private(&a.out.join(format!("{}.key", i.name)), &i.key_pem)?;
    }
    println!(
        "murmur certs: {} — ca.pem, world.pem/.key (for {}) and agent-0 … agent-{} .pem/.key; \
         give each host ca.pem and its own processes' files only",
        a.out.display(),
        ["localhost", "127.0.0.1", "::1"]
            .iter()
            .map(|s| s.to_string())
            .chain(a.world_host.iter().cloned())
            .collect::<Vec<_>>()
            .join(", "),
        a.agents - 1
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_process_gets_a_certificate_named_for_it() {
        let (ca, issued) = issue(3, &["198.18.0.1".into()]).unwrap();
        assert!(ca.starts_with("-----BEGIN CERTIFICATE-----"));
        let names: Vec<&str> = issued.iter().map(|i| i.name.as_str()).collect();
        assert_eq!(names, ["world", "agent-0", "agent-1", "agent-2"]);
        assert!(issued.iter().all(|i| i.key_pem.contains("PRIVATE KEY")));
        // Each key is its own.
        assert_ne!(issued[1].key_pem, issued[2].key_pem);
    }
}

//! `dualcam keys`: the deployment's CA and its hosts' keys for the bridge's mutual TLS
//! (issue 42). The library is [`dualcam_keys`]; this is its command line.

use std::path::PathBuf;

/// Arguments of `dualcam keys`.
#[derive(Debug, clap::Args)]
pub struct KeysArgs {
    #[command(subcommand)]
    pub op: KeysOp,
}

#[derive(Debug, clap::Subcommand)]
pub enum KeysOp {
    /// Make the deployment's certificate authority in DIR (ca.pem, ca.key; 0600 in a 0700
    /// directory). Keep DIR on the machine that makes the hosts' keys: ca.key never travels.
    Init {
        /// Where (default keys).
        #[arg(default_value = "keys")]
        dir: PathBuf,
        /// The CA's lifetime, days.
        #[arg(long, default_value_t = dualcam_keys::CA_DAYS, value_parser = clap::value_parser!(u32).range(1..=36_500))]
        days: u32,
        /// A label in the CA's name (default: the directory's name).
        #[arg(long)]
        label: Option<String>,
    },
    /// Make host NAME's key and certificate, signed by the CA in --dir, into DIR/NAME/
    /// (ca.pem, host.pem, host.key): copy that directory to the host (its bridge's --keys).
    Host {
        /// The host's name: its bridge's --host (and the peer's --peer).
        name: String,
        /// The CA's directory (default keys).
        #[arg(long, default_value = "keys")]
        dir: PathBuf,
        /// The certificate's lifetime, days.
        #[arg(long, default_value_t = dualcam_keys::HOST_DAYS, value_parser = clap::value_parser!(u32).range(1..=3650))]
        days: u32,
        /// Another address or DNS name the host is known by (repeatable).
        #[arg(long = "san")]
        sans: Vec<String>,
    },
    /// Check host NAME's keys in DIR as its bridge will (key mode, name, CA, validity).
    Check {
        /// The host's name.
        name: String,
        /// The host's key directory (default keys/NAME).
        #[arg(long)]
        dir: Option<PathBuf>,
    },
}

pub fn run(a: KeysArgs) -> anyhow::Result<()> {
    match a.op {
        KeysOp::Init { dir, days, label } => {
            let label = label.unwrap_or_else(|| {
                dir.canonicalize()
                    .ok()
                    .and_then(|d| d.file_name().map(|n| n.to_string_lossy().into_owned()))
                    .unwrap_or_else(|| "keys".into())
            });
            let f = dualcam_keys::init(&dir, &label, days)?;
            println!(
                "deployment CA made: {} (certificate), {} (private key: keep it here, never copy it)",
                f.cert.display(),
                f.key.display()
            );
            println!(
                "next: dualcam keys host NAME --dir {} for each host",
                dir.display()
            );
        }
        KeysOp::Host {
            name,
            dir,
            days,
            sans,
        } => {
            let f = dualcam_keys::host(&dir, &name, days, &sans)?;
            dualcam_keys::load(&f.dir, &name)?;
            println!(
                "host {name}: {} ({}, {}, {}), valid {days} days",
                f.dir.display(),
                dualcam_keys::CA_CERT,
                dualcam_keys::HOST_CERT,
                dualcam_keys::HOST_KEY
            );
            println!(
                "copy it to {name} as keys/{name} (e.g. scp -rp {} {name}:dualcam/keys/), where its bridge finds it",
                f.dir.display()
            );
        }
        KeysOp::Check { name, dir } => {
            let dir = dir.unwrap_or_else(|| PathBuf::from("keys").join(&name));
            let k = dualcam_keys::load(&dir, &name)?;
            println!(
                "host {name}: {} is signed by {}, valid {:.0} more days",
                k.cert.display(),
                k.ca.display(),
                k.days_left()
            );
        }
    }
    Ok(())
}

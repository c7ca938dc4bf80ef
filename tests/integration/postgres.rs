//! A throwaway PostgreSQL server from the Debian package: a fresh cluster in
//! a temporary directory, on loopback, trust authentication, stopped and
//! removed on drop. As root, the server runs as the package's `postgres`
//! user (PostgreSQL refuses to run as root). Shared with benches/cluster.rs.

use std::net::TcpStream;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

pub struct Postgres {
    child: Child,
    dir: PathBuf,
    bin: PathBuf,
    port: u16,
    tls: bool,
    user: Option<(u32, u32)>,
    /// `postgres://torquelab@127.0.0.1:PORT/postgres`.
    pub url: String,
}

/// The newest installed server's bin directory, e.g. /usr/lib/postgresql/15/bin.
fn server_bin() -> Option<PathBuf> {
    let mut versions: Vec<(u32, PathBuf)> = std::fs::read_dir("/usr/lib/postgresql")
        .ok()?
        .filter_map(|e| e.ok())
        .filter_map(|e| Some((e.file_name().to_str()?.parse().ok()?, e.path().join("bin"))))
        .filter(|(_, bin): &(u32, PathBuf)| bin.join("postgres").exists())
        .collect();
    versions.sort();
    versions.pop().map(|(_, bin)| bin)
}

/// uid and gid of the `postgres` user, when running as root.
fn run_as() -> Option<(u32, u32)> {
    use std::os::unix::fs::MetadataExt;
    if std::fs::metadata("/proc/self").ok()?.uid() != 0 {
        return None;
    }
    let passwd = std::fs::read_to_string("/etc/passwd").ok()?;
    passwd.lines().find_map(|line| {
        let fields: Vec<&str> = line.split(':').collect();
        (fields.first() == Some(&"postgres"))
            .then(|| Some((fields[2].parse().ok()?, fields[3].parse().ok()?)))?
    })
}

impl Postgres {
    pub fn start() -> Self {
        Self::start_with(false)
    }

    /// A server that also accepts TLS, with a certificate for 127.0.0.1 signed
    /// by a CA of its own, at [`Postgres::ca`].
    #[allow(dead_code)] // The benchmarks share this file and do not use TLS.
    pub fn start_with_tls() -> Self {
        Self::start_with(true)
    }

    /// The server's (postmaster's) process id.
    #[allow(dead_code)] // Used by the benchmarks.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// The CA certificate of a TLS server.
    #[allow(dead_code)]
    pub fn ca(&self) -> PathBuf {
        self.dir.join("ca.pem")
    }

    fn start_with(tls: bool) -> Self {
        let bin = server_bin().or_else(|| {
            // On a fresh Debian machine (as root) install it, as .ci/run does.
            let _ = Command::new("apt-get").args(["install", "-y", "-qq", "postgresql"]).status();
            server_bin()
        });
        let bin = bin.expect("PostgreSQL is missing: install Debian's postgresql (apt-get install postgresql), as .ci/run does");
        let user = run_as();
        let dir = tempfile::Builder::new().prefix("torquelab-pg-").tempdir_in("/tmp").unwrap().keep();
        if let Some((uid, gid)) = user {
            std::os::unix::fs::chown(&dir, Some(uid), Some(gid)).unwrap();
        }
        let data = dir.join("data");
        let status = as_user(Command::new(bin.join("initdb")), user)
            .args(["--auth=trust", "--username=torquelab", "--encoding=UTF8", "--no-sync", "-D"])
            .arg(&data)
            .stdout(Stdio::null())
            .status()
            .unwrap();
        assert!(status.success(), "initdb failed");
        if tls {
            certificates(&dir, user);
        }
        let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
        let url = format!("postgres://torquelab@127.0.0.1:{port}/postgres");
        let child = spawn(&bin, &dir, port, tls, user);
        let server = Self { child, dir, bin, port, tls, user, url };
        server.wait_ready();
        server
    }

    /// Stops the server (a fast shutdown: clients are disconnected), waits
    /// `down`, and starts it again on the same data and port.
    #[allow(dead_code)] // Not used by the benchmarks.
    pub fn restart(&mut self, down: Duration) {
        self.stop();
        std::thread::sleep(down);
        self.child = spawn(&self.bin, &self.dir, self.port, self.tls, self.user);
        self.wait_ready();
    }

    fn stop(&mut self) {
        // SIGINT: fast shutdown (clients are disconnected).
        let _ = Command::new("kill").args(["-INT", &self.child.id().to_string()]).status();
        let deadline = Instant::now() + Duration::from_secs(20);
        while self.child.try_wait().ok().flatten().is_none() && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(50));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    fn wait_ready(&self) {
        let deadline = Instant::now() + Duration::from_secs(30);
        loop {
            let ready = TcpStream::connect(("127.0.0.1", self.port)).is_ok()
                && Command::new(self.bin.join("pg_isready"))
                    .args(["-h", "127.0.0.1", "-p", &self.port.to_string(), "-q"])
                    .status()
                    .is_ok_and(|s| s.success());
            if ready {
                return;
            }
            let log = std::fs::read_to_string(self.dir.join("server.log")).unwrap_or_default();
            assert!(Instant::now() < deadline, "PostgreSQL did not start: {log}");
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    /// The rows of one query (psql's unaligned output, `|` between fields).
    pub fn query(&self, sql: &str) -> Vec<String> {
        let psql = Path::new("/usr/bin/psql");
        let out = Command::new(if psql.exists() { psql.to_path_buf() } else { self.bin.join("psql") })
            .args(["-X", "-A", "-t", "-v", "ON_ERROR_STOP=1", "-d", &self.url, "-c", sql])
            .output()
            .unwrap();
        assert!(out.status.success(), "psql: {}", String::from_utf8_lossy(&out.stderr));
        String::from_utf8(out.stdout).unwrap().lines().map(str::to_string).collect()
    }
}

/// The server on `dir`'s cluster, logging to `dir`/server.log (appended to).
fn spawn(bin: &Path, dir: &Path, port: u16, tls: bool, user: Option<(u32, u32)>) -> Child {
    let ssl = [
        format!("ssl={}", if tls { "on" } else { "off" }),
        format!("ssl_cert_file={}", dir.join("server.pem").display()),
        format!("ssl_key_file={}", dir.join("server.key").display()),
    ];
    let log = std::fs::OpenOptions::new().create(true).append(true).open(dir.join("server.log")).unwrap();
    as_user(Command::new(bin.join("postgres")), user)
        .arg("-D")
        .arg(dir.join("data"))
        .args(["-p", &port.to_string(), "-k"])
        .arg(dir)
        .args(["-c", "listen_addresses=127.0.0.1", "-c", "fsync=off", "-c", "max_connections=200"])
        .args(ssl.iter().flat_map(|setting| ["-c", setting.as_str()]))
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .unwrap()
}

/// A CA, and a server certificate for 127.0.0.1 and localhost signed by it (openssl).
fn certificates(dir: &Path, user: Option<(u32, u32)>) {
    let openssl = |args: &[&str]| {
        let out = Command::new("openssl").args(args).current_dir(dir).output().expect("openssl runs");
        assert!(out.status.success(), "openssl {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    };
    let subject = |cn: &str| format!("/CN={cn}");
    openssl(&[
        "req",
        "-x509",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-days",
        "2",
        "-subj",
        &subject("torquelab test CA"),
        "-keyout",
        "ca.key",
        "-out",
        "ca.pem",
    ]);
    openssl(&[
        "req",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-subj",
        &subject("127.0.0.1"),
        "-keyout",
        "server.key",
        "-out",
        "server.csr",
    ]);
    std::fs::write(dir.join("san.ext"), "subjectAltName=IP:127.0.0.1,DNS:localhost\n").unwrap();
    openssl(&[
        "x509",
        "-req",
        "-in",
        "server.csr",
        "-CA",
        "ca.pem",
        "-CAkey",
        "ca.key",
        "-CAcreateserial",
        "-days",
        "2",
        "-extfile",
        "san.ext",
        "-out",
        "server.pem",
    ]);
    let key = dir.join("server.key");
    std::fs::set_permissions(&key, std::os::unix::fs::PermissionsExt::from_mode(0o600)).unwrap();
    if let Some((uid, gid)) = user {
        for file in ["server.key", "server.pem"] {
            std::os::unix::fs::chown(dir.join(file), Some(uid), Some(gid)).unwrap();
        }
    }
}

fn as_user(mut command: Command, user: Option<(u32, u32)>) -> Command {
    if let Some((uid, gid)) = user {
        command.uid(uid).gid(gid);
    }
    command.env_remove("PGDATA");
    command
}

impl Drop for Postgres {
    fn drop(&mut self) {
        self.stop();
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

//! Runs a launch's nodes: as child processes of this binary with log prefixes, respawn and
//! ordered shutdown (SIGTERM in reverse start order, SIGKILL after the stop timeout), or as tasks
//! on one zenoh session in this process.

use super::file::{LaunchFile, NodeSpec, node_args};
use anyhow::{Context, Result, bail};
use coax_wire::{Node, ParamArgs, Shutdown};
use std::io::{BufRead, BufReader};
use std::process::Stdio;
use std::process::{Child, Command};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// What a node is doing, for the status line and `/diagnostics`.
#[derive(Debug, Clone, PartialEq)]
pub struct NodeRun {
    /// node name
    pub name: String,
    /// process id while running
    pub pid: Option<u32>,
    /// running, respawning, failed, stopped
    pub state: &'static str,
    /// restarts so far
    pub respawns: u32,
    /// how the last run ended
    pub last_exit: Option<String>,
}

/// The launch's node table, shared with the monitor.
pub type NodeTable = Arc<Mutex<Vec<NodeRun>>>;

fn set(table: &NodeTable, i: usize, f: impl FnOnce(&mut NodeRun)) {
    if let Ok(mut t) = table.lock()
        && let Some(n) = t.get_mut(i)
    {
        f(n);
    }
}

fn spawn(spec: &NodeSpec, args: &[String]) -> Result<Child> {
    let exe = std::env::current_exe().context("cannot find this executable to start the nodes")?;
    let mut child = Command::new(exe)
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .with_context(|| format!("cannot start node {}", spec.name))?;
    // each line of the node's output, prefixed with its name (threads: the streams block)
    if let Some(out) = child.stdout.take() {
        prefix_lines(spec.name.clone(), out);
    }
    if let Some(err) = child.stderr.take() {
        prefix_lines(spec.name.clone(), err);
    }
    Ok(child)
}

fn prefix_lines(name: String, stream: impl std::io::Read + Send + 'static) {
    std::thread::spawn(move || {
        for line in BufReader::new(stream).lines() {
            match line {
                Ok(l) => eprintln!("[{name}] {l}"),
                Err(_) => return,
            }
        }
    });
}

/// SIGTERM to the child. std and tokio only send SIGKILL; `kill(1)` sends the signal without an
/// `unsafe` libc call here.
fn terminate(child: &Child) {
    let _ = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status();
}

/// Run every node as a child process until `stop`; returns each node's final exit description.
pub async fn run_processes(
    f: &LaunchFile,
    table: NodeTable,
    mut stop: Shutdown,
) -> Result<Vec<(String, String)>> {
    let endpoint = f.launch.endpoint.clone();
    let mut children: Vec<Option<Child>> = Vec::new();
    let mut due: Vec<Option<Instant>> = vec![None; f.nodes.len()];
    for (i, spec) in f.nodes.iter().enumerate() {
        let child = spawn(spec, &node_args(f, spec, &endpoint))?;
        set(&table, i, |n| {
            n.pid = Some(child.id());
            n.state = "running";
        });
        children.push(Some(child));
    }
    let mut poll = tokio::time::interval(Duration::from_millis(100));
    loop {
        tokio::select! {
            _ = stop.wait() => break,
            _ = poll.tick() => {}
        }
        for (i, spec) in f.nodes.iter().enumerate() {
            if let Some(child) = children[i].as_mut()
                && let Ok(Some(status)) = child.try_wait()
            {
                let how = describe(status);
                children[i] = None;
                let respawns = table.lock().map(|t| t[i].respawns).unwrap_or(0);
                if f.respawns(spec) && respawns < f.launch.max_respawns {
                    eprintln!(
                        "[launch] {} exited ({how}); respawning in {} ms (respawn {}/{})",
                        spec.name,
                        f.launch.respawn_delay_ms,
                        respawns + 1,
                        f.launch.max_respawns
                    );
                    due[i] = Some(Instant::now() + Duration::from_millis(f.launch.respawn_delay_ms));
                    set(&table, i, |n| {
                        n.state = "respawning";
                        n.pid = None;
                        n.last_exit = Some(how);
                    });
                } else {
                    eprintln!("[launch] {} exited ({how}); not respawned", spec.name);
                    set(&table, i, |n| {
                        n.state = "failed";
                        n.pid = None;
                        n.last_exit = Some(how);
                    });
                }
            }
            if due[i].is_some_and(|t| Instant::now() >= t) {
                due[i] = None;
                match spawn(spec, &node_args(f, spec, &endpoint)) {
                    Ok(child) => {
                        set(&table, i, |n| {
                            n.pid = Some(child.id());
                            n.state = "running";
                            n.respawns += 1;
                        });
                        children[i] = Some(child);
                    }
                    Err(e) => eprintln!("[launch] cannot respawn {}: {e:#}", spec.name),
                }
            }
        }
    }
    // ordered shutdown: the consumers of data first, the sources last
    let mut exits = Vec::new();
    for (i, spec) in f.nodes.iter().enumerate().rev() {
        let Some(mut child) = children[i].take() else {
            let last = table
                .lock()
                .ok()
                .and_then(|t| t[i].last_exit.clone())
                .unwrap_or_else(|| "not running".into());
            exits.push((spec.name.clone(), last));
            continue;
        };
        terminate(&child);
        let deadline = Instant::now() + Duration::from_millis(f.launch.stop_timeout_ms);
        let how = loop {
            match child.try_wait() {
                Ok(Some(s)) => break describe(s),
                Ok(None) if Instant::now() < deadline => tokio::time::sleep(Duration::from_millis(20)).await,
                Ok(None) => {
                    let _ = child.kill();
                    let _ = child.wait();
                    break "killed after the stop timeout".to_owned();
                }
                Err(e) => break format!("wait failed: {e}"),
            }
        };
        set(&table, i, |n| {
            n.state = "stopped";
            n.pid = None;
            n.last_exit = Some(how.clone());
        });
        exits.push((spec.name.clone(), how));
    }
    exits.reverse();
    Ok(exits)
}

fn describe(s: std::process::ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (s.code(), s.signal()) {
        (Some(c), _) => format!("exit {c}"),
        (None, Some(sig)) => format!("signal {sig}"),
        _ => "unknown".into(),
    }
}

fn params(spec: &NodeSpec) -> ParamArgs {
    ParamArgs {
        params_file: spec.params_file.clone(),
        params: spec.params.clone(),
        remaps: spec.remap.clone(),
    }
}

/// Run every node as a task on `session` (one process, one zenoh session) until `stop`.
pub async fn run_in_process(
    f: &LaunchFile,
    session: zenoh::Session,
    table: NodeTable,
    stop: Shutdown,
) -> Result<Vec<(String, String)>> {
    let domain = f.launch.domain_id;
    let mut tasks = Vec::new();
    for (i, spec) in f.nodes.iter().enumerate() {
        let p = params(spec);
        let mut node = Node::on_session(&spec.name, "/", domain, session.clone()).await?;
        node.set_remaps(&p.remaps)?;
        let stop = stop.clone();
        let fut: std::pin::Pin<Box<dyn std::future::Future<Output = Result<()>> + Send>> =
            match spec.name.as_str() {
                "lens_controller" => {
                    Box::pin(coax_lens_controller::run::run(node, coax_wire::params::load(&p)?, stop))
                }
                "pattern_projector" => {
                    Box::pin(coax_pattern_projector::run::run(node, coax_wire::params::load(&p)?, stop))
                }
                "camera_grabber" => {
                    Box::pin(coax_camera_grabber::run::run(node, coax_wire::params::load(&p)?, stop))
                }
                "depth_estimator" => {
                    Box::pin(coax_depth_estimator::run::run(node, coax_wire::params::load(&p)?, stop))
                }
                "subrange_merger" => {
                    Box::pin(coax_subrange_merger::run::run(node, coax_wire::params::load(&p)?, stop))
                }
                "foxglove_bridge" => {
                    Box::pin(coax_foxglove_bridge::run::run(node, coax_wire::params::load(&p)?, stop))
                }
                other => bail!("{other} runs only as a process (leave out --in-process)"),
            };
        set(&table, i, |n| n.state = "running");
        tasks.push((spec.name.clone(), i, tokio::spawn(fut)));
    }
    let mut exits = Vec::new();
    for (name, i, t) in tasks.into_iter().rev() {
        let how = match t.await {
            Ok(Ok(())) => "exit 0".to_owned(),
            Ok(Err(e)) => format!("error: {e:#}"),
            Err(e) => format!("task failed: {e}"),
        };
        set(&table, i, |n| {
            n.state = "stopped";
            n.last_exit = Some(how.clone());
        });
        exits.push((name, how));
    }
    exits.reverse();
    Ok(exits)
}

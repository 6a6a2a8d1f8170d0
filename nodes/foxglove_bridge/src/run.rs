//! The foxglove_bridge's main, as a library function: one TCP port that serves the viewer page
//! over HTTP(S) and the Foxglove WebSocket protocol over WS(S); topics found on the ROS graph
//! (rmw_zenoh liveliness tokens) are advertised as channels and received from zenoh only while
//! a client subscribes to them, so on-demand products (`/coax/points/decimated`, the compressed
//! streams) are computed only while someone watches.

use crate::bridge::{Bridge, ClientId, Effect, TopicSpec};
use crate::config::BridgeConfig;
use crate::http;
use crate::protocol::{ChannelId, SUBPROTOCOL};
use anyhow::{Context, Result, bail};
use coax_msgs::diagnostic_msgs::DiagnosticArray;
use coax_msgs::topics;
use coax_wire::diag::Status;
use coax_wire::liveliness::{ADMIN_SPACE, EntityKind, parse_entity_token};
use coax_wire::params::{ParamError, Params};
use coax_wire::{Node, Qos, RawSubscriber, Shutdown, TopicKey, TopicType, system_time_ns};
use futures_util::{SinkExt, StreamExt};
use std::collections::{BTreeMap, HashMap, HashSet, VecDeque};
use std::net::SocketAddr;
use std::pin::Pin;
use std::sync::{Arc, Mutex};
use std::task::{Context as TaskContext, Poll};
use std::time::Duration;
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt, ReadBuf};
use tokio::net::TcpListener;
use tokio::sync::{Notify, mpsc, oneshot};
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::handshake::server::{Request, Response};
use tokio_tungstenite::tungstenite::protocol::WebSocketConfig;

/// Node name on the graph.
pub const NODE: &str = "foxglove_bridge";

/// Time a client gets to send its request head.
const HEAD_TIMEOUT: Duration = Duration::from_secs(10);

/// Command-line arguments of the node.
pub type Args = coax_wire::NodeArgs;

impl Params for BridgeConfig {
    fn validate(&self) -> Result<(), ParamError> {
        self.check().map_err(|(k, r)| ParamError::new(k, r))
    }
}

/// The node as a process: open zenoh from the arguments, stop on SIGINT/SIGTERM.
pub async fn main(args: Args) -> Result<()> {
    let (node, params, stop) = coax_wire::start_node::<BridgeConfig>(NODE, &args).await?;
    run(node, params, stop).await
}

/// Per-client outbox: text first (an `advertise` must precede data of its channel), then the
/// engine's pending frames.
struct ClientIo {
    texts: VecDeque<String>,
    wake: Arc<Notify>,
}

struct Shared {
    bridge: Mutex<Bridge>,
    clients: Mutex<HashMap<ClientId, ClientIo>>,
}

impl Shared {
    fn bridge(&self) -> std::sync::MutexGuard<'_, Bridge> {
        // a panic while holding the lock is a bug; the state is still consistent enough to serve
        self.bridge.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn clients(&self) -> std::sync::MutexGuard<'_, HashMap<ClientId, ClientIo>> {
        self.clients.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Deliver text effects to their clients; return the topic effects for the main loop.
    fn dispatch(&self, effects: Vec<Effect>) -> Vec<Effect> {
        let mut topic_effects = Vec::new();
        let mut clients = self.clients();
        for e in effects {
            match e {
                Effect::Text { client, text } => {
                    if let Some(io) = clients.get_mut(&client) {
                        io.texts.push_back(text);
                        io.wake.notify_one();
                    }
                }
                other => topic_effects.push(other),
            }
        }
        topic_effects
    }

    fn wake(&self, ids: &[ClientId]) {
        let clients = self.clients();
        for id in ids {
            if let Some(io) = clients.get(id) {
                io.wake.notify_one();
            }
        }
    }
}

/// A topic being received for the bridge.
struct Receiving {
    stop: oneshot::Sender<()>,
    task: tokio::task::JoinHandle<()>,
}

/// What the graph says about a topic: its type and the publishers' tokens.
struct GraphTopic {
    key: TopicKey,
    publishers: HashSet<String>,
}

/// Run the node on `node` until `stop`.
pub async fn run(node: Node, params: BridgeConfig, mut stop: Shutdown) -> Result<()> {
    let drops = node.watch_drops();
    let addr: SocketAddr = format!("{}:{}", params.bind_address, params.port)
        .parse()
        .with_context(|| format!("bind_address {:?} with port {}", params.bind_address, params.port))?;
    let listener = TcpListener::bind(addr).await.with_context(|| {
        format!("cannot listen on {addr} (is another bridge or Foxglove server running? set -p port=…)")
    })?;
    let local = listener.local_addr()?;
    let tls = match (&params.tls_certificate, &params.tls_private_key) {
        (Some(c), Some(k)) => Some(crate::tls::acceptor(c, k)?),
        _ if params.tls_self_signed => {
            let names = params.self_signed_names();
            let (acceptor, fingerprint) = crate::tls::self_signed(&names)?;
            tracing::info!(
                "TLS: a self-signed certificate for {} (SHA-256 {fingerprint}): the browser asks once \
                 whether to trust it; compare this fingerprint before you do",
                names.join(", ")
            );
            Some(acceptor)
        }
        _ => None,
    };
    let (http_scheme, ws_scheme) = if tls.is_some() { ("https", "wss") } else { ("http", "ws") };
    tracing::info!(
        "viewer: {http_scheme}://{local}/  Foxglove: open connection {ws_scheme}://{local} (foxglove.websocket.v1)"
    );
    if !params.is_loopback() {
        tracing::warn!(
            "listening on {local}: anyone who can reach this address can read every bridged topic{}",
            if tls.is_some() { "" } else { "; without TLS browsers refuse WebXR off localhost" }
        );
    }
    let session_id = format!("{:x}", system_time_ns());
    let metadata = BTreeMap::from([
        ("sensor".to_owned(), "coax".to_owned()),
        ("viewer".to_owned(), format!("{http_scheme}://{local}/")),
    ]);
    let shared = Arc::new(Shared {
        bridge: Mutex::new(Bridge::new("coax foxglove_bridge", &session_id, metadata)),
        clients: Mutex::new(HashMap::new()),
    });
    let (effects_tx, mut effects_rx) = mpsc::unbounded_channel::<Vec<Effect>>();
    let graph_key = format!("{ADMIN_SPACE}/{}/**", node.domain_id());
    let graph = node
        .session()
        .liveliness()
        .declare_subscriber(graph_key.as_str())
        .history(true)
        .await
        .map_err(|e| anyhow::anyhow!("liveliness subscriber {graph_key}: {e}"))?;
    let diag_pub = node.publisher::<DiagnosticArray>(topics::DIAGNOSTICS, Qos::default()).await?;
    let mut diag_every = tokio::time::interval(Duration::from_secs(1));
    let mut graph_topics: HashMap<String, GraphTopic> = HashMap::new();
    let mut receiving: HashMap<ChannelId, Receiving> = HashMap::new();
    let mut conn_tasks = tokio::task::JoinSet::new();
    let mut refused_connections = 0u64;
    let mut last_error = String::new();
    loop {
        tokio::select! {
            _ = stop.wait() => break,
            accepted = listener.accept() => {
                let (stream, peer) = match accepted {
                    Ok(a) => a,
                    Err(e) => {
                        // EMFILE and friends: wait instead of spinning on accept
                        last_error = format!("accept: {e}");
                        tracing::warn!("{last_error}");
                        tokio::time::sleep(Duration::from_millis(100)).await;
                        continue;
                    }
                };
                let full = shared.clients().len() >= params.max_clients as usize;
                if full {
                    refused_connections += 1;
                }
                let (shared, tx, tls) = (shared.clone(), effects_tx.clone(), tls.clone());
                conn_tasks.spawn(async move {
                    let r = match tls {
                        Some(acceptor) => match acceptor.accept(stream).await {
                            Ok(s) => serve(s, peer, shared, tx, full).await,
                            Err(e) => Err(anyhow::anyhow!("TLS handshake: {e}")),
                        },
                        None => serve(stream, peer, shared, tx, full).await,
                    };
                    if let Err(e) = r {
                        tracing::debug!(%peer, "connection ended: {e:#}");
                    }
                });
            }
            Some(_) = conn_tasks.join_next(), if !conn_tasks.is_empty() => {}
            sample = graph.recv_async() => {
                let Ok(sample) = sample else { bail!("the liveliness subscriber closed") };
                let token = sample.key_expr().as_str().to_owned();
                let Some(e) = parse_entity_token(&token) else { continue };
                if e.kind != EntityKind::Publisher || !params.bridges(&e.topic) {
                    continue;
                }
                let effects = if sample.kind() == zenoh::sample::SampleKind::Put {
                    on_publisher(&shared, &mut graph_topics, &node, e, token)
                } else {
                    on_publisher_gone(&shared, &mut graph_topics, &e.topic, &token)
                };
                for effect in shared.dispatch(effects) {
                    topic_effect(&node, &shared, &graph_topics, &mut receiving, effect).await;
                }
            }
            Some(effects) = effects_rx.recv() => {
                for effect in effects {
                    topic_effect(&node, &shared, &graph_topics, &mut receiving, effect).await;
                }
            }
            _ = diag_every.tick() => {
                let now = system_time_ns().max(0) as u64;
                let status = diagnostics(&shared, local, http_scheme, refused_connections, &last_error)
                    .transport(&drops.latest());
                diag_pub.publish(&status.array(now)).await?;
            }
        }
    }
    tracing::info!("stopping: closing {} connection(s)", shared.clients().len());
    conn_tasks.abort_all();
    for (_, r) in receiving.drain() {
        let _ = r.stop.send(());
        let _ = r.task.await;
    }
    drop(graph);
    diag_pub.close().await?;
    node.close().await?;
    Ok(())
}

fn on_publisher(
    shared: &Shared,
    graph: &mut HashMap<String, GraphTopic>,
    node: &Node,
    e: coax_wire::liveliness::GraphEntity,
    token: String,
) -> Vec<Effect> {
    let ros_name = ros_type(&e.dds_type);
    let Some(info) = coax_msgs::types::schema_for(&ros_name) else {
        tracing::debug!(topic = %e.topic, type_name = %ros_name, "type unknown to this build: not bridged");
        return Vec::new();
    };
    if info.type_hash != e.type_hash {
        tracing::warn!(topic = %e.topic, type_name = %ros_name, "type hash differs from this build's: not bridged");
        return Vec::new();
    }
    let Ok(topic_type) = TopicType::new(info.ros_name, &info.type_hash) else { return Vec::new() };
    let g = graph.entry(e.topic.clone()).or_insert_with(|| GraphTopic {
        key: TopicKey { domain_id: node.domain_id(), topic: e.topic.clone(), topic_type },
        publishers: HashSet::new(),
    });
    if g.key.topic_type.ros_name != ros_name {
        return Vec::new();
    }
    g.publishers.insert(token);
    let spec = TopicSpec {
        topic: e.topic.clone(),
        type_name: info.ros_name.to_owned(),
        schema_text: info.schema_text.clone(),
    };
    match shared.bridge().add_topic(spec) {
        Ok(effects) => effects,
        Err(why) => {
            tracing::warn!("{why}");
            Vec::new()
        }
    }
}

fn on_publisher_gone(
    shared: &Shared,
    graph: &mut HashMap<String, GraphTopic>,
    topic: &str,
    token: &str,
) -> Vec<Effect> {
    let Some(g) = graph.get_mut(topic) else { return Vec::new() };
    g.publishers.remove(token);
    if !g.publishers.is_empty() {
        return Vec::new();
    }
    graph.remove(topic);
    shared.bridge().remove_topic(topic)
}

/// `sensor_msgs::msg::dds_::Image_` → `sensor_msgs/msg/Image`.
fn ros_type(dds: &str) -> String {
    dds.replace("::dds_::", "::").trim_end_matches('_').replace("::", "/")
}

async fn topic_effect(
    node: &Node,
    shared: &Arc<Shared>,
    graph: &HashMap<String, GraphTopic>,
    receiving: &mut HashMap<ChannelId, Receiving>,
    effect: Effect,
) {
    match effect {
        Effect::StartTopic { channel, topic } => {
            let Some(g) = graph.get(&topic) else { return };
            let key = g.key.key_expr();
            // best effort, newest only: the bridge is the slow consumer that must not hold the
            // sensor back (a reliable publisher's blocking congestion control waits for it)
            match node.raw_subscriber(&key, Qos::sensor_data()).await {
                Ok(sub) => {
                    let (stop_tx, stop_rx) = oneshot::channel();
                    let task = tokio::spawn(forward(sub, channel, shared.clone(), stop_rx));
                    receiving.insert(channel, Receiving { stop: stop_tx, task });
                    tracing::info!(%topic, "receiving (a client subscribed)");
                }
                Err(e) => tracing::warn!(%topic, "cannot subscribe: {e}"),
            }
        }
        Effect::StopTopic { channel, topic } => {
            if let Some(r) = receiving.remove(&channel) {
                let _ = r.stop.send(());
                let _ = r.task.await;
                tracing::info!(%topic, "stopped receiving (no client subscribes)");
            }
        }
        Effect::Text { .. } => {}
    }
}

async fn forward(
    mut sub: RawSubscriber,
    channel: ChannelId,
    shared: Arc<Shared>,
    mut stop: oneshot::Receiver<()>,
) {
    loop {
        tokio::select! {
            _ = &mut stop => break,
            s = sub.recv() => match s {
                Ok(sample) => {
                    let now = system_time_ns().max(0) as u64;
                    let wake = shared.bridge().publish(channel, now, Arc::new(sample.payload));
                    shared.wake(&wake);
                }
                Err(_) => break,
            }
        }
    }
    let _ = sub.close().await;
}

fn diagnostics(shared: &Shared, local: SocketAddr, scheme: &str, refused: u64, last_error: &str) -> Status {
    let bridge = shared.bridge();
    let mut s = Status::new(NODE, "")
        .kv("url", format!("{scheme}://{local}/"))
        .kv("clients", bridge.clients().count())
        .kv("channels", bridge.channels().count())
        .kv("connections_refused_full", refused);
    for (ch, subscribers, messages_in) in bridge.channels().filter(|c| c.1 > 0) {
        s = s
            .kv(&format!("{}/subscribers", ch.topic), subscribers)
            .kv(&format!("{}/messages_in", ch.topic), messages_in);
    }
    for (id, name, c) in bridge.clients() {
        let k = format!("client_{id}");
        s = s
            .kv(&format!("{k}/peer"), name)
            .kv(&format!("{k}/frames_sent"), c.frames_sent)
            .kv(&format!("{k}/bytes_sent"), c.bytes_sent)
            .kv(&format!("{k}/replaced_by_newer"), c.replaced)
            .kv(&format!("{k}/requests_refused"), c.refused);
    }
    if !last_error.is_empty() {
        s = s.warn(last_error.to_owned());
    }
    s
}

/// A stream that first yields `prefix` (the request head already read to tell a page request
/// from a WebSocket upgrade), then the rest of `inner`.
struct Prefixed<S> {
    prefix: Vec<u8>,
    at: usize,
    inner: S,
}

impl<S: AsyncRead + Unpin> AsyncRead for Prefixed<S> {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut TaskContext<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<std::io::Result<()>> {
        if self.at < self.prefix.len() {
            let n = buf.remaining().min(self.prefix.len() - self.at);
            let at = self.at;
            buf.put_slice(&self.prefix[at..at + n]);
            self.at += n;
            return Poll::Ready(Ok(()));
        }
        Pin::new(&mut self.inner).poll_read(cx, buf)
    }
}

impl<S: AsyncWrite + Unpin> AsyncWrite for Prefixed<S> {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut TaskContext<'_>,
        buf: &[u8],
    ) -> Poll<std::io::Result<usize>> {
        Pin::new(&mut self.inner).poll_write(cx, buf)
    }
    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut TaskContext<'_>) -> Poll<std::io::Result<()>> {
        Pin::new(&mut self.inner).poll_flush(cx)
    }
    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut TaskContext<'_>) -> Poll<std::io::Result<()>> {
        Pin::new(&mut self.inner).poll_shutdown(cx)
    }
}

/// Read the request head (bytes past it are kept: they belong to the stream).
async fn read_head<S: AsyncRead + Unpin>(
    stream: &mut S,
) -> Result<(Vec<u8>, Result<http::RequestHead, http::HeadError>)> {
    let mut buf = Vec::with_capacity(1024);
    let mut chunk = [0u8; 2048];
    loop {
        match http::head_len(&buf) {
            Ok(Some(n)) => {
                let head = http::parse_head(&buf[..n]);
                return Ok((buf, head));
            }
            Ok(None) => {}
            Err(e) => return Ok((buf, Err(e))),
        }
        let n = stream.read(&mut chunk).await.context("reading the request")?;
        if n == 0 {
            bail!("connection closed before the request head ended");
        }
        buf.extend_from_slice(&chunk[..n]);
    }
}

type Tx = mpsc::UnboundedSender<Vec<Effect>>;

async fn serve<S: AsyncRead + AsyncWrite + Unpin>(
    mut stream: S,
    peer: SocketAddr,
    shared: Arc<Shared>,
    tx: Tx,
    full: bool,
) -> Result<()> {
    let (buf, head) = tokio::time::timeout(HEAD_TIMEOUT, read_head(&mut stream))
        .await
        .context("no request head within 10 s")??;
    let head = match head {
        Ok(h) => h,
        Err(e) => {
            stream.write_all(&http::bad_request(&e)).await?;
            return Ok(stream.shutdown().await?);
        }
    };
    if !head.is_websocket_upgrade() {
        stream.write_all(&http::respond(&head)).await?;
        return Ok(stream.shutdown().await?);
    }
    let offers =
        head.header("sec-websocket-protocol").is_some_and(|v| v.split(',').any(|p| p.trim() == SUBPROTOCOL));
    if !offers || full {
        let body = if full {
            "too many clients (max_clients)\n".to_owned()
        } else {
            format!("this server speaks the {SUBPROTOCOL} subprotocol: offer it in Sec-WebSocket-Protocol\n")
        };
        let status = if full { "503 Service Unavailable" } else { "400 Bad Request" };
        let r = format!(
            "HTTP/1.1 {status}\r\nContent-Type: text/plain\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
            body.len()
        );
        stream.write_all(r.as_bytes()).await?;
        return Ok(stream.shutdown().await?);
    }
    let config = WebSocketConfig::default().max_message_size(Some(crate::protocol::MAX_CLIENT_TEXT_LEN));
    let choose = |_req: &Request, mut resp: Response| {
        resp.headers_mut()
            .insert("Sec-WebSocket-Protocol", SUBPROTOCOL.parse().expect("a valid header value"));
        Ok(resp)
    };
    let ws = tokio_tungstenite::accept_hdr_async_with_config(
        Prefixed { prefix: buf, at: 0, inner: stream },
        choose,
        Some(config),
    )
    .await
    .context("WebSocket handshake")?;
    let (mut sink, mut source) = ws.split();
    let wake = Arc::new(Notify::new());
    let (id, first) = shared.bridge().connect(&peer.to_string());
    shared.clients().insert(id, ClientIo { texts: first.into(), wake: wake.clone() });
    wake.notify_one();
    tracing::info!(%peer, client = id, "client connected");
    let result: Result<()> = async {
        loop {
            tokio::select! {
                m = source.next() => {
                    let effects = match m {
                        Some(Ok(Message::Text(t))) => shared.bridge().client_text(id, t.as_str()),
                        Some(Ok(Message::Binary(b))) => shared.bridge().client_binary(id, &b),
                        Some(Ok(Message::Close(_))) | None => break,
                        Some(Ok(_)) => continue,
                        Some(Err(e)) => return Err(anyhow::anyhow!("receiving: {e}")),
                    };
                    let topic_effects = shared.dispatch(effects);
                    if !topic_effects.is_empty() {
                        let _ = tx.send(topic_effects);
                    }
                }
                _ = wake.notified() => {
                    loop {
                        let text = shared.clients().get_mut(&id).and_then(|io| io.texts.pop_front());
                        if let Some(t) = text {
                            sink.send(Message::Text(t.into())).await.context("sending")?;
                            continue;
                        }
                        let Some(frame) = shared.bridge().next_frame(id) else { break };
                        sink.send(Message::Binary(frame.into())).await.context("sending")?;
                    }
                }
            }
        }
        Ok(())
    }
    .await;
    shared.clients().remove(&id);
    let effects = shared.bridge().disconnect(id);
    let _ = tx.send(effects);
    tracing::info!(%peer, client = id, "client disconnected");
    result
}

//! `Node`: one zenoh session plus the ROS 2 graph identity of a Coax node, and the publishers and
//! subscribers it declares.
//!
//! Everything a ROS 2 system on rmw_zenoh needs to see a Coax topic is done here: the data key
//! (names.rs), the 33-byte attachment on every put (attachment.rs) and the `NN`/`MP`/`MS` liveliness
//! tokens (liveliness.rs). Node logic never sees zenoh types; it gets and hands over messages,
//! attachments and plain flags.
//!
//! Lifecycle. Declaration order is data path first, token second, so that whoever discovers the
//! token can already exchange data; `close` undeclares in reverse (token, matching listener, data
//! path) and `Node::close` withdraws the node token before closing the session. Dropping a handle
//! undeclares too (zenoh undeclares on drop), in the same order thanks to the field order.
//!
//! Entity ids: one node per session, so the node id is 0 and entities count from 1, as rmw_zenoh
//! does within a context.

use std::collections::HashMap;
use std::marker::PhantomData;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::time::{SystemTime, UNIX_EPOCH};

use coax_msgs::RosMessage;
use zenoh::Session;
use zenoh::liveliness::LivelinessToken;
use zenoh::matching::MatchingListener;
use zenoh::qos::CongestionControl;
use zenoh::sample::Sample;

use crate::args::CommonArgs;
use crate::attachment::{Attachment, GID_LEN};
use crate::error::WireError;
use crate::gate::{CloseOnDrop, Counters, CountersHandle, DropReason, Gate, Inbox, SubscriberCounters};
use crate::liveliness::{self, EntityKind, NodeIdentity};
use crate::names::{self, TopicKey, TopicType};
use crate::qos::{Durability, History, Qos, Reliability};

/// The command-line arguments of every sensor node: zenoh and graph arguments, parameters.
#[derive(Debug, Clone, clap::Args)]
pub struct NodeArgs {
    #[command(flatten)]
    /// zenoh and graph arguments
    pub common: CommonArgs,
    #[command(flatten)]
    /// parameters and remaps
    pub params: crate::params::ParamArgs,
}

/// What a node's `main` does before its loop: its parameters loaded and checked, SIGINT/SIGTERM
/// taken over, the zenoh session opened, the remaps applied.
pub async fn start_node<P: crate::params::Params>(
    name: &str,
    args: &NodeArgs,
) -> Result<(Node, P, crate::signals::Shutdown), crate::NodeStartError> {
    let params: P = crate::params::load(&args.params)?;
    let stop = crate::signals::Shutdown::on_signals(name).map_err(crate::NodeStartError::Signals)?;
    let mut node = Node::open(name, &args.common).await?;
    node.set_remaps(&args.params.remaps)?;
    Ok((node, params, stop))
}

/// Current time in ns since the UNIX epoch, for callers that do not inject a clock.
pub fn system_time_ns() -> i64 {
    // before 1970 only on a broken clock; 0 is as good a stamp as any there
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| i64::try_from(d.as_nanos()).unwrap_or(i64::MAX))
        .unwrap_or(0)
}

struct NodeShared {
    session: Session,
    identity: NodeIdentity,
    node_token: String,
    next_entity_id: AtomicU32,
    /// the node opened the session (and closes it); nodes sharing a launch's session do not
    owns_session: bool,
    /// topic remaps (fully qualified from → to), as `ros2 run … --remap from:=to`
    remaps: Vec<(String, String)>,
    /// the session's shared-memory pool, MiB, when this node configured it (`--shm-pool-mib`)
    shm_pool_mib: Option<u32>,
}

/// The graph identity of one declared publisher or subscription.
struct EntityDecl {
    token_key: String,
    gid: [u8; GID_LEN],
}

impl NodeShared {
    fn declare_entity(&self, kind: EntityKind, topic: &str, ty: &TopicType, qos: &Qos) -> EntityDecl {
        let id = self.next_entity_id.fetch_add(1, Ordering::Relaxed);
        let token_key = liveliness::entity_token(&self.identity, id, kind, topic, ty, qos);
        let gid = liveliness::gid_from_token(&token_key);
        EntityDecl { token_key, gid }
    }

    async fn token(&self, key: &str) -> Result<LivelinessToken, WireError> {
        self.session
            .liveliness()
            .declare_token(key.to_owned())
            .await
            .map_err(|e| WireError::zenoh("declare_token", key, e))
    }
}

/// A Coax node on the zenoh network.
pub struct Node {
    // token before shared: dropping a Node withdraws the token before the session may close
    token: Option<LivelinessToken>,
    shared: Arc<NodeShared>,
}

impl std::fmt::Debug for Node {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Node").field("token", &self.shared.node_token).finish()
    }
}

impl Node {
    /// Open a session from the shared command-line arguments and announce the node.
    pub async fn open(name: &str, args: &CommonArgs) -> Result<Self, WireError> {
        let config = args.zenoh_config()?;
        let mut node = Self::open_with_config(name, &args.namespace, args.domain_id()?, config).await?;
        if let Some(shared) = Arc::get_mut(&mut node.shared) {
            shared.shm_pool_mib = args.shm_pool_mib.filter(|mib| *mib > 0);
        }
        Ok(node)
    }

    /// Open with an explicit zenoh config (tests, embedding).
    pub async fn open_with_config(
        name: &str,
        namespace: &str,
        domain_id: u32,
        config: zenoh::Config,
    ) -> Result<Self, WireError> {
        names::validate_node_name(name)?;
        names::validate_namespace(namespace)?;
        let session = zenoh::open(config).await.map_err(|e| WireError::zenoh("open", name, e))?;
        Self::announce(name, namespace, domain_id, session, true).await
    }

    /// A node on a session someone else opened (an in-process launch runs every node on one
    /// session); `close` withdraws the node's token but leaves the session open.
    pub async fn on_session(
        name: &str,
        namespace: &str,
        domain_id: u32,
        session: Session,
    ) -> Result<Self, WireError> {
        names::validate_node_name(name)?;
        names::validate_namespace(namespace)?;
        Self::announce(name, namespace, domain_id, session, false).await
    }

    async fn announce(
        name: &str,
        namespace: &str,
        domain_id: u32,
        session: Session,
        owns_session: bool,
    ) -> Result<Self, WireError> {
        let identity = NodeIdentity {
            domain_id,
            zid: session.zid().to_string(),
            node_id: 0,
            enclave: "/".to_owned(),
            namespace: namespace.to_owned(),
            name: name.to_owned(),
        };
        let node_token = liveliness::node_token(&identity);
        let shared = Arc::new(NodeShared {
            session,
            identity,
            node_token,
            next_entity_id: AtomicU32::new(1),
            owns_session,
            remaps: Vec::new(),
            shm_pool_mib: None,
        });
        let token = shared.token(&shared.node_token).await?;
        Ok(Self { token: Some(token), shared })
    }

    /// Watch what this node's zenoh runtime drops (access control, congestion), refreshed
    /// once a second, for [`crate::diag::Status::transport`].
    pub fn watch_drops(&self) -> crate::drops::DropWatch {
        crate::drops::DropWatch::start(
            self.shared.session.clone(),
            std::time::Duration::from_secs(1),
            self.shared.shm_pool_mib,
        )
    }

    /// The session's shared-memory pool, MiB, when this node configured one (`--shm-pool-mib`).
    pub fn shm_pool_mib(&self) -> Option<u32> {
        self.shared.shm_pool_mib
    }

    /// Node name.
    pub fn name(&self) -> &str {
        &self.shared.identity.name
    }

    /// Node namespace.
    pub fn namespace(&self) -> &str {
        &self.shared.identity.namespace
    }

    /// ROS domain id.
    pub fn domain_id(&self) -> u32 {
        self.shared.identity.domain_id
    }

    /// zenoh session id as it appears in liveliness tokens.
    pub fn zid(&self) -> &str {
        &self.shared.identity.zid
    }

    /// The node's `NN` liveliness key expression.
    pub fn liveliness_token(&self) -> &str {
        &self.shared.node_token
    }

    /// Fully qualified name of `topic` for this node (relative names go under the namespace),
    /// after the node's remaps.
    pub fn resolve_topic(&self, topic: &str) -> Result<String, WireError> {
        let fqn = names::fully_qualified_topic(self.namespace(), topic)?;
        match self.shared.remaps.iter().find(|(from, _)| *from == fqn) {
            Some((_, to)) => Ok(to.clone()),
            None => Ok(fqn),
        }
    }

    /// Remap topics (`from:=to`, names resolved against the namespace). Call before declaring
    /// publishers and subscribers.
    pub fn set_remaps(&mut self, remaps: &[String]) -> Result<(), WireError> {
        let mut parsed = Vec::new();
        for r in remaps {
            let Some((from, to)) = r.split_once(":=") else {
                return Err(WireError::InvalidName {
                    what: "remap",
                    name: r.clone(),
                    reason: "expected FROM:=TO",
                });
            };
            let from = names::fully_qualified_topic(self.namespace(), from)?;
            let to = names::fully_qualified_topic(self.namespace(), to)?;
            parsed.push((from, to));
        }
        match Arc::get_mut(&mut self.shared) {
            Some(shared) => {
                shared.remaps = parsed;
                Ok(())
            }
            None => Err(WireError::InvalidName {
                what: "remap",
                name: remaps.join(" "),
                reason: "remaps must be set before any publisher or subscriber is declared",
            }),
        }
    }

    /// The underlying session, for adapters (e.g. a graph monitor). Node logic should not need it.
    pub fn session(&self) -> &Session {
        &self.shared.session
    }

    /// Declare a typed publisher.
    pub async fn publisher<M: RosMessage>(&self, topic: &str, qos: Qos) -> Result<Publisher<M>, WireError> {
        let raw = self.raw_publisher(topic, TopicType::of::<M>(), qos).await?;
        Ok(Publisher { raw, _type: PhantomData })
    }

    /// Declare a publisher for a type known only by name and hash (bag play).
    pub async fn raw_publisher(
        &self,
        topic: &str,
        topic_type: TopicType,
        qos: Qos,
    ) -> Result<RawPublisher, WireError> {
        topic_type.validate()?;
        let topic = self.resolve_topic(topic)?;
        let qos = check_qos(&topic, qos)?;
        let key = names::topic_key(self.domain_id(), &topic, &topic_type);
        let decl = self.shared.declare_entity(EntityKind::Publisher, &topic, &topic_type, &qos);
        // pub_data.cpp: DROP unless RELIABLE + KEEP_ALL, which must never lose a sample
        let congestion = if qos.reliability == Reliability::Reliable && qos.history == History::KeepAll {
            CongestionControl::Block
        } else {
            CongestionControl::Drop
        };
        let publisher = self
            .shared
            .session
            .declare_publisher(key.clone())
            .congestion_control(congestion)
            .await
            .map_err(|e| WireError::zenoh("declare_publisher", &key, e))?;
        let matched = Arc::new(AtomicBool::new(false));
        let flag = matched.clone();
        // zenoh calls back once with `true` at declaration if subscribers already exist, then on
        // every change, so the flag never needs polling
        let listener = publisher
            .matching_listener()
            .callback(move |status| flag.store(status.matching(), Ordering::Release))
            .await
            .map_err(|e| WireError::zenoh("matching_listener", &key, e))?;
        let token = self.shared.token(&decl.token_key).await?;
        Ok(RawPublisher {
            token: Some(token),
            listener: Some(listener),
            publisher: Some(publisher),
            matched,
            next_sequence: tokio::sync::Mutex::new(1),
            gid: decl.gid,
            key,
            token_key: decl.token_key,
            topic,
            topic_type,
            _session: self.shared.session.clone(),
        })
    }

    /// Declare a typed subscriber.
    pub async fn subscriber<M: RosMessage>(&self, topic: &str, qos: Qos) -> Result<Subscriber<M>, WireError> {
        let topic = self.resolve_topic(topic)?;
        let qos = check_qos(&topic, qos)?;
        let ty = TopicType::of::<M>();
        let key = names::topic_key(self.domain_id(), &topic, &ty);
        let decl = self.shared.declare_entity(EntityKind::Subscription, &topic, &ty, &qos);
        let (subscriber, inbox, gate) = self.declare_inbox(&key, &qos).await?;
        let token = self.shared.token(&decl.token_key).await?;
        Ok(Subscriber {
            token: Some(token),
            subscriber: Some(subscriber),
            inbox,
            gate,
            gid: decl.gid,
            token_key: decl.token_key,
            topic,
            _session: self.shared.session.clone(),
            _type: PhantomData,
        })
    }

    /// Subscribe to every topic matching `key_expr` (e.g. `0/coax/**`) without knowing their types;
    /// each sample comes with the topic, type and hash parsed from its key. An `MS` token is declared
    /// for each topic the first time a sample of it arrives.
    pub async fn raw_subscriber(&self, key_expr: &str, qos: Qos) -> Result<RawSubscriber, WireError> {
        let qos = check_qos(key_expr, qos)?;
        let (subscriber, inbox, gate) = self.declare_inbox(key_expr, &qos).await?;
        Ok(RawSubscriber {
            tokens: HashMap::new(),
            subscriber: Some(subscriber),
            inbox,
            gate,
            qos,
            node: self.shared.clone(),
        })
    }

    async fn declare_inbox(
        &self,
        key: &str,
        qos: &Qos,
    ) -> Result<(zenoh::pubsub::Subscriber<()>, Arc<Inbox<Sample>>, Gate), WireError> {
        let counters = Arc::new(Counters::default());
        let inbox = Inbox::new(qos.queue_depth(), counters.clone());
        let guard = CloseOnDrop(inbox.clone());
        let arrivals = counters.clone();
        let subscriber = self
            .shared
            .session
            .declare_subscriber(key.to_owned())
            .callback(move |sample| {
                // sequence gaps are counted on arrival, before the queue can drop anything
                if let Some(a) = sample.attachment().and_then(|b| Attachment::parse(&b.to_bytes()).ok()) {
                    arrivals.arrived(a.source_gid, a.sequence_number);
                }
                guard.0.push(sample)
            })
            .await
            .map_err(|e| WireError::zenoh("declare_subscriber", key, e))?;
        Ok((subscriber, inbox, Gate::new(key.to_owned(), counters)))
    }

    /// Withdraw the node token and close the session if the node opened it. Entities still
    /// alive stop working.
    pub async fn close(mut self) -> Result<(), WireError> {
        if let Some(token) = self.token.take() {
            token
                .undeclare()
                .await
                .map_err(|e| WireError::zenoh("undeclare_token", &self.shared.node_token, e))?;
        }
        if !self.shared.owns_session {
            return Ok(());
        }
        self.shared.session.close().await.map_err(|e| WireError::zenoh("close", self.name(), e))
    }
}

/// Durability TRANSIENT_LOCAL needs zenoh-ext's AdvancedPublisher/AdvancedSubscriber (zenoh
/// `unstable`); advertising it without serving history would mislead late joiners, so refuse.
fn check_qos(topic: &str, qos: Qos) -> Result<Qos, WireError> {
    let qos = qos.normalized();
    if qos.durability == Durability::TransientLocal {
        return Err(WireError::UnsupportedQos {
            topic: topic.to_owned(),
            reason: "TRANSIENT_LOCAL durability (latched topics) is not implemented",
        });
    }
    Ok(qos)
}

/// Publisher for a topic given by type name and hash; payloads are CDR bytes.
pub struct RawPublisher {
    // field order = drop order: token, matching listener, publisher
    token: Option<LivelinessToken>,
    listener: Option<MatchingListener<()>>,
    publisher: Option<zenoh::pubsub::Publisher<'static>>,
    matched: Arc<AtomicBool>,
    /// held across the put so sequence numbers reach the wire in order
    next_sequence: tokio::sync::Mutex<i64>,
    gid: [u8; GID_LEN],
    key: String,
    token_key: String,
    topic: String,
    topic_type: TopicType,
    _session: Session,
}

impl std::fmt::Debug for RawPublisher {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RawPublisher").field("key", &self.key).field("matched", &self.is_matched()).finish()
    }
}

impl RawPublisher {
    /// Publish CDR bytes (encapsulation header included) stamped now.
    pub async fn publish_encoded(&self, payload: Vec<u8>) -> Result<Attachment, WireError> {
        self.publish_encoded_at(payload, system_time_ns()).await
    }

    /// Publish CDR bytes with the caller's source timestamp (ns since the UNIX epoch).
    pub async fn publish_encoded_at(
        &self,
        payload: Vec<u8>,
        source_timestamp_ns: i64,
    ) -> Result<Attachment, WireError> {
        let Some(publisher) = &self.publisher else {
            return Err(WireError::Closed { key: self.key.clone() });
        };
        let mut next = self.next_sequence.lock().await;
        let attachment = Attachment { sequence_number: *next, source_timestamp_ns, source_gid: self.gid };
        publisher
            .put(payload)
            .attachment(attachment.encode())
            .await
            .map_err(|e| WireError::zenoh("put", &self.key, e))?;
        // only a sample that left counts, so a failed put leaves no gap that looks like a loss
        *next += 1;
        Ok(attachment)
    }

    /// Whether any subscriber matches this publisher right now (kept current by zenoh's matching
    /// listener; use it to skip work nobody consumes). Subscribers of the same session count too,
    /// e.g. a raw `<domain>/coax/**` subscriber of the same node.
    pub fn is_matched(&self) -> bool {
        self.matched.load(Ordering::Acquire)
    }

    /// GID carried in the attachment (XXH3-128 of the `MP` token).
    pub fn gid(&self) -> [u8; GID_LEN] {
        self.gid
    }

    /// Data key expression.
    pub fn key_expr(&self) -> &str {
        &self.key
    }

    /// `MP` liveliness key expression.
    pub fn liveliness_token(&self) -> &str {
        &self.token_key
    }

    /// Fully qualified topic name.
    pub fn topic(&self) -> &str {
        &self.topic
    }

    /// Type identity.
    pub fn topic_type(&self) -> &TopicType {
        &self.topic_type
    }

    /// Undeclare token, matching listener and publisher, in that order.
    pub async fn close(mut self) -> Result<(), WireError> {
        if let Some(t) = self.token.take() {
            t.undeclare().await.map_err(|e| WireError::zenoh("undeclare_token", &self.token_key, e))?;
        }
        if let Some(l) = self.listener.take() {
            l.undeclare().await.map_err(|e| WireError::zenoh("undeclare_matching_listener", &self.key, e))?;
        }
        if let Some(p) = self.publisher.take() {
            p.undeclare().await.map_err(|e| WireError::zenoh("undeclare_publisher", &self.key, e))?;
        }
        Ok(())
    }
}

/// Typed publisher.
pub struct Publisher<M> {
    raw: RawPublisher,
    _type: PhantomData<fn(&M)>,
}

impl<M> std::fmt::Debug for Publisher<M> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        self.raw.fmt(f)
    }
}

impl<M: RosMessage> Publisher<M> {
    /// Encode and publish `msg` stamped now.
    pub async fn publish(&self, msg: &M) -> Result<Attachment, WireError> {
        self.raw.publish_encoded(coax_msgs::encode(msg)).await
    }

    /// Encode and publish `msg` with the caller's source timestamp (ns since the UNIX epoch).
    pub async fn publish_at(&self, msg: &M, source_timestamp_ns: i64) -> Result<Attachment, WireError> {
        self.raw.publish_encoded_at(coax_msgs::encode(msg), source_timestamp_ns).await
    }

    /// Publish bytes already encoded as `M` (bag play), stamped now.
    pub async fn publish_encoded(&self, payload: Vec<u8>) -> Result<Attachment, WireError> {
        self.raw.publish_encoded(payload).await
    }

    /// Publish bytes already encoded as `M` with the caller's source timestamp.
    pub async fn publish_encoded_at(
        &self,
        payload: Vec<u8>,
        source_timestamp_ns: i64,
    ) -> Result<Attachment, WireError> {
        self.raw.publish_encoded_at(payload, source_timestamp_ns).await
    }

    /// See [`RawPublisher::is_matched`].
    pub fn is_matched(&self) -> bool {
        self.raw.is_matched()
    }

    /// The untyped publisher underneath (key, token, GID accessors).
    pub fn raw(&self) -> &RawPublisher {
        &self.raw
    }

    /// Undeclare; see [`RawPublisher::close`].
    pub async fn close(self) -> Result<(), WireError> {
        self.raw.close().await
    }
}

/// A decoded message and its attachment.
#[derive(Debug, Clone, PartialEq)]
pub struct Received<M> {
    /// the message
    pub msg: M,
    /// sequence number, source timestamp and publisher GID
    pub attachment: Attachment,
}

/// Attachment of `sample`, or the reason to drop it (counted and warned through `gate`).
fn admit_attachment(gate: &mut Gate, sample: &Sample) -> Option<Attachment> {
    let key = sample.key_expr().as_str();
    let Some(bytes) = sample.attachment() else {
        gate.drop_sample(DropReason::NoAttachment, key, &"sample has no attachment");
        return None;
    };
    match Attachment::parse(&bytes.to_bytes()) {
        Ok(a) => Some(a),
        Err(e) => {
            gate.drop_sample(DropReason::BadAttachment, key, &e);
            None
        }
    }
}

/// Typed subscriber. Samples without a valid attachment or with a payload that does not decode
/// as `M` are counted and dropped; `recv` only returns an error once the subscriber is closed.
pub struct Subscriber<M> {
    token: Option<LivelinessToken>,
    subscriber: Option<zenoh::pubsub::Subscriber<()>>,
    inbox: Arc<Inbox<Sample>>,
    gate: Gate,
    gid: [u8; GID_LEN],
    token_key: String,
    topic: String,
    _session: Session,
    _type: PhantomData<fn() -> M>,
}

impl<M> std::fmt::Debug for Subscriber<M> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Subscriber").field("key", &self.gate.key).field("counters", &self.counters()).finish()
    }
}

impl<M> Subscriber<M> {
    /// Counter snapshot.
    pub fn counters(&self) -> SubscriberCounters {
        CountersHandle(self.gate.counters.clone()).get()
    }

    /// A handle another task can read the counters through.
    pub fn counters_handle(&self) -> CountersHandle {
        CountersHandle(self.gate.counters.clone())
    }

    /// Data key expression.
    pub fn key_expr(&self) -> &str {
        &self.gate.key
    }

    /// `MS` liveliness key expression.
    pub fn liveliness_token(&self) -> &str {
        &self.token_key
    }

    /// GID of this subscription (XXH3-128 of its token).
    pub fn gid(&self) -> [u8; GID_LEN] {
        self.gid
    }

    /// Fully qualified topic name.
    pub fn topic(&self) -> &str {
        &self.topic
    }

    /// Undeclare the token, then the subscriber.
    pub async fn close(mut self) -> Result<(), WireError> {
        if let Some(t) = self.token.take() {
            t.undeclare().await.map_err(|e| WireError::zenoh("undeclare_token", &self.token_key, e))?;
        }
        if let Some(s) = self.subscriber.take() {
            s.undeclare().await.map_err(|e| WireError::zenoh("undeclare_subscriber", &self.gate.key, e))?;
        }
        Ok(())
    }
}

impl<M: RosMessage> Subscriber<M> {
    /// Next valid message; waits as long as needed. Errors only when closed.
    pub async fn recv(&mut self) -> Result<Received<M>, WireError> {
        loop {
            let Some(sample) = self.inbox.pop().await else {
                return Err(WireError::Closed { key: self.gate.key.clone() });
            };
            if let Some(r) = self.admit(&sample) {
                return Ok(r);
            }
        }
    }

    /// Next valid message already queued, without waiting.
    pub fn try_recv(&mut self) -> Option<Received<M>> {
        while let Some(sample) = self.inbox.try_pop() {
            if let Some(r) = self.admit(&sample) {
                return Some(r);
            }
        }
        None
    }

    /// Next message with a valid attachment, not decoded: for a consumer that looks at every
    /// message's header but needs the body of only some (the launcher's monitor times every cloud
    /// and keeps the last). Decode errors surface from [`Undecoded::decode`], not the counters.
    pub async fn recv_undecoded(&mut self) -> Result<Undecoded<M>, WireError> {
        loop {
            let Some(sample) = self.inbox.pop().await else {
                return Err(WireError::Closed { key: self.gate.key.clone() });
            };
            if let Some(attachment) = admit_attachment(&mut self.gate, &sample) {
                self.gate.accept();
                return Ok(Undecoded { sample, attachment, _type: PhantomData });
            }
        }
    }

    fn admit(&mut self, sample: &Sample) -> Option<Received<M>> {
        let attachment = admit_attachment(&mut self.gate, sample)?;
        match coax_msgs::decode::<M>(&sample.payload().to_bytes()) {
            Ok(msg) => {
                self.gate.accept();
                Some(Received { msg, attachment })
            }
            Err(e) => {
                self.gate.drop_sample(DropReason::Decode, sample.key_expr().as_str(), &e);
                None
            }
        }
    }
}

/// A received sample of `M`, its payload still as it arrived (in shared memory it stays there).
pub struct Undecoded<M> {
    sample: Sample,
    /// sequence number, source timestamp and publisher GID
    pub attachment: Attachment,
    _type: PhantomData<fn() -> M>,
}

impl<M> std::fmt::Debug for Undecoded<M> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Undecoded")
            .field("key", &self.sample.key_expr().as_str())
            .field("payload_len", &self.sample.payload().len())
            .field("attachment", &self.attachment)
            .finish()
    }
}

impl<M: RosMessage> Undecoded<M> {
    /// Payload size in bytes.
    pub fn payload_len(&self) -> usize {
        self.sample.payload().len()
    }

    /// Copy the payload into `out` (cleared first, its allocation reused): for a consumer that keeps
    /// a message longer than it takes to read it, without holding the publisher's shared-memory
    /// buffer meanwhile (the pool is sized for what subscribers take, not for what they keep).
    pub fn copy_payload_into(&self, out: &mut Vec<u8>) {
        out.clear();
        for slice in self.sample.payload().slices() {
            out.extend_from_slice(slice);
        }
    }

    /// Decode the whole message.
    pub fn decode(&self) -> Result<M, coax_msgs::CdrError> {
        coax_msgs::decode::<M>(&self.sample.payload().to_bytes())
    }

    /// The `std_msgs/Header` a message such as an Image or PointCloud2 begins with, read from the
    /// payload's first bytes only (a payload that arrived in fragments is not joined for it).
    pub fn leading_header(&self) -> Result<coax_msgs::std_msgs::Header, coax_msgs::CdrError> {
        use std::io::Read as _;
        // encapsulation, stamp, frame id length and a frame id of up to 240 bytes
        const PREFIX: u64 = 256;
        let payload = self.sample.payload();
        let mut prefix = Vec::with_capacity(PREFIX as usize);
        // reading a ZBytes from memory cannot fail; a short read only shortens the prefix
        let _ = payload.reader().take(PREFIX).read_to_end(&mut prefix);
        match coax_msgs::decode_leading(&prefix) {
            Err(_) if prefix.len() < payload.len() => coax_msgs::decode_leading(&payload.to_bytes()),
            r => r,
        }
    }
}

/// One sample of a raw subscription: the wire bytes and what the key says about them.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RawSample {
    /// domain, topic and type parsed from the sample's key
    pub key: TopicKey,
    /// CDR payload exactly as received (encapsulation header included)
    pub payload: Vec<u8>,
    /// the sample's attachment
    pub attachment: Attachment,
}

/// Subscriber on a key pattern for samples of unknown types (the bag recorder).
pub struct RawSubscriber {
    // MS tokens first so they are withdrawn before the subscriber goes
    tokens: HashMap<String, (LivelinessToken, String)>,
    subscriber: Option<zenoh::pubsub::Subscriber<()>>,
    inbox: Arc<Inbox<Sample>>,
    gate: Gate,
    qos: Qos,
    node: Arc<NodeShared>,
}

impl std::fmt::Debug for RawSubscriber {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RawSubscriber")
            .field("key", &self.gate.key)
            .field("topics", &self.tokens.len())
            .finish()
    }
}

impl RawSubscriber {
    /// Next valid sample; errors when closed or when a new topic's `MS` token cannot be declared.
    pub async fn recv(&mut self) -> Result<RawSample, WireError> {
        loop {
            let Some(sample) = self.inbox.pop().await else {
                return Err(WireError::Closed { key: self.gate.key.clone() });
            };
            let key_str = sample.key_expr().as_str();
            let key = match names::parse_topic_key(key_str) {
                Ok(k) => k,
                Err(e) => {
                    self.gate.drop_sample(DropReason::BadKey, key_str, &e);
                    continue;
                }
            };
            let Some(attachment) = admit_attachment(&mut self.gate, &sample) else {
                continue;
            };
            if !self.tokens.contains_key(key_str) {
                let decl = self.node.declare_entity(
                    EntityKind::Subscription,
                    &key.topic,
                    &key.topic_type,
                    &self.qos,
                );
                let token = self.node.token(&decl.token_key).await?;
                self.tokens.insert(key_str.to_owned(), (token, decl.token_key));
            }
            self.gate.accept();
            return Ok(RawSample { key, payload: sample.payload().to_bytes().into_owned(), attachment });
        }
    }

    /// Counter snapshot.
    pub fn counters(&self) -> SubscriberCounters {
        CountersHandle(self.gate.counters.clone()).get()
    }

    /// A handle another task can read the counters through.
    pub fn counters_handle(&self) -> CountersHandle {
        CountersHandle(self.gate.counters.clone())
    }

    /// `MS` tokens declared so far, one per topic seen.
    pub fn liveliness_tokens(&self) -> Vec<&str> {
        self.tokens.values().map(|(_, k)| k.as_str()).collect()
    }

    /// Stop taking new samples (the zenoh subscriber is undeclared) but keep those already
    /// queued: [`recv`](Self::recv) returns them, then reports the subscriber closed. A recorder
    /// stopping writes what it had received instead of dropping it.
    pub async fn stop_receiving(&mut self) -> Result<(), WireError> {
        if let Some(s) = self.subscriber.take() {
            s.undeclare().await.map_err(|e| WireError::zenoh("undeclare_subscriber", &self.gate.key, e))?;
        }
        self.inbox.close();
        Ok(())
    }

    /// Undeclare the topic tokens, then the subscriber.
    pub async fn close(mut self) -> Result<(), WireError> {
        for (_, (token, key)) in self.tokens.drain() {
            token.undeclare().await.map_err(|e| WireError::zenoh("undeclare_token", &key, e))?;
        }
        if let Some(s) = self.subscriber.take() {
            s.undeclare().await.map_err(|e| WireError::zenoh("undeclare_subscriber", &self.gate.key, e))?;
        }
        Ok(())
    }
}

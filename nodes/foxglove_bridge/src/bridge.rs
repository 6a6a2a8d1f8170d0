//! The bridge's transport-free engine: which topics are advertised as channels, which client
//! subscribed to what, and per client the newest unsent message of each channel.
//!
//! Latest frame wins: a client that reads slower than a topic is published keeps one pending
//! message per channel; a newer one replaces it and the replacement is counted. Frames are
//! handed out round-robin over the channels, so a big topic (a 9 MB cloud) does not crowd out
//! the small ones (diagnostics, JPEG) on the same connection. The engine never blocks and owns
//! no socket: the runtime feeds it samples and client text and drains frames per client.

use crate::protocol::{self, Channel, ChannelId, ClientMessage, ProtocolError, StatusLevel, SubscriptionId};
use std::collections::{BTreeMap, HashMap};
use std::sync::Arc;

/// A connection's id, assigned by [`Bridge::connect`].
pub type ClientId = u64;

/// What the runtime must do after an engine call.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Effect {
    /// the first client subscribed to this channel: start receiving its topic
    StartTopic {
        /// channel
        channel: ChannelId,
        /// topic
        topic: String,
    },
    /// the last client left this channel: stop receiving its topic
    StopTopic {
        /// channel
        channel: ChannelId,
        /// topic
        topic: String,
    },
    /// send this text message to the client
    Text {
        /// to whom
        client: ClientId,
        /// JSON
        text: String,
    },
}

/// A topic as the bridge knows it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TopicSpec {
    /// ROS topic
    pub topic: String,
    /// ROS type
    pub type_name: String,
    /// `ros2msg` schema text
    pub schema_text: String,
}

/// Counters of one client, for diagnostics.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ClientCounters {
    /// messageData frames handed out
    pub frames_sent: u64,
    /// payload bytes handed out
    pub bytes_sent: u64,
    /// pending messages replaced by a newer one before the client took them
    pub replaced: u64,
    /// client messages refused (malformed, unsupported, unknown channel)
    pub refused: u64,
}

#[derive(Debug, Clone)]
struct Pending {
    subscription: SubscriptionId,
    log_time_ns: u64,
    payload: Arc<Vec<u8>>,
}

#[derive(Debug, Default)]
struct ClientState {
    name: String,
    /// subscription id → channel
    subscriptions: HashMap<SubscriptionId, ChannelId>,
    /// channel → subscription id (one subscription per channel and client)
    by_channel: HashMap<ChannelId, SubscriptionId>,
    pending: BTreeMap<ChannelId, Pending>,
    /// the channel served last; the next frame comes from the channel after it
    last_served: Option<ChannelId>,
    counters: ClientCounters,
}

#[derive(Debug)]
struct ChannelState {
    channel: Channel,
    subscribers: usize,
    messages_in: u64,
}

/// The engine. One per bridge, shared by the runtime's tasks behind a mutex.
#[derive(Debug)]
pub struct Bridge {
    name: String,
    session_id: String,
    metadata: BTreeMap<String, String>,
    channels: BTreeMap<ChannelId, ChannelState>,
    by_topic: HashMap<String, ChannelId>,
    next_channel: ChannelId,
    clients: BTreeMap<ClientId, ClientState>,
    next_client: ClientId,
}

impl Bridge {
    /// An engine announcing itself as `name`; `session_id` changes when the bridge restarts
    /// (clients then drop their state), `metadata` goes into `serverInfo`.
    pub fn new(name: &str, session_id: &str, metadata: BTreeMap<String, String>) -> Self {
        Self {
            name: name.to_owned(),
            session_id: session_id.to_owned(),
            metadata,
            channels: BTreeMap::new(),
            by_topic: HashMap::new(),
            next_channel: 1,
            clients: BTreeMap::new(),
            next_client: 1,
        }
    }

    /// Advertise a topic to every client (a no-op if it is known with this type). A topic seen
    /// with a second type keeps its first one: the error names both.
    pub fn add_topic(&mut self, spec: TopicSpec) -> Result<Vec<Effect>, String> {
        if let Some(id) = self.by_topic.get(&spec.topic) {
            let known = &self.channels[id].channel.schema_name;
            if *known == spec.type_name {
                return Ok(Vec::new());
            }
            return Err(format!(
                "{} is advertised as {known}; a publisher of {} on it is not bridged",
                spec.topic, spec.type_name
            ));
        }
        let id = self.next_channel;
        self.next_channel += 1;
        let channel = Channel {
            id,
            topic: spec.topic.clone(),
            encoding: "cdr".into(),
            schema_name: spec.type_name,
            schema: spec.schema_text,
            schema_encoding: "ros2msg".into(),
        };
        let text = protocol::advertise(std::slice::from_ref(&channel));
        self.channels.insert(id, ChannelState { channel, subscribers: 0, messages_in: 0 });
        self.by_topic.insert(spec.topic, id);
        Ok(self.clients.keys().map(|&client| Effect::Text { client, text: text.clone() }).collect())
    }

    /// Withdraw a topic (its last publisher left): unadvertise it, drop its subscriptions.
    pub fn remove_topic(&mut self, topic: &str) -> Vec<Effect> {
        let Some(id) = self.by_topic.remove(topic) else { return Vec::new() };
        let mut out = Vec::new();
        if let Some(st) = self.channels.remove(&id)
            && st.subscribers > 0
        {
            out.push(Effect::StopTopic { channel: id, topic: topic.to_owned() });
        }
        let text = protocol::unadvertise(&[id]);
        for (&client, c) in &mut self.clients {
            if let Some(sub) = c.by_channel.remove(&id) {
                c.subscriptions.remove(&sub);
            }
            c.pending.remove(&id);
            out.push(Effect::Text { client, text: text.clone() });
        }
        out
    }

    /// A new connection: its id and the messages it gets first (`serverInfo`, then `advertise`
    /// of every known channel).
    pub fn connect(&mut self, name: &str) -> (ClientId, Vec<String>) {
        let id = self.next_client;
        self.next_client += 1;
        self.clients.insert(id, ClientState { name: name.to_owned(), ..ClientState::default() });
        let mut first = vec![protocol::server_info(&self.name, &self.session_id, &self.metadata)];
        if !self.channels.is_empty() {
            let all: Vec<Channel> = self.channels.values().map(|c| c.channel.clone()).collect();
            first.push(protocol::advertise(&all));
        }
        (id, first)
    }

    /// A connection closed: its subscriptions end.
    pub fn disconnect(&mut self, client: ClientId) -> Vec<Effect> {
        let Some(c) = self.clients.remove(&client) else { return Vec::new() };
        c.by_channel.keys().filter_map(|&ch| self.release(ch)).collect()
    }

    fn release(&mut self, channel: ChannelId) -> Option<Effect> {
        let st = self.channels.get_mut(&channel)?;
        st.subscribers = st.subscribers.saturating_sub(1);
        (st.subscribers == 0).then(|| Effect::StopTopic { channel, topic: st.channel.topic.clone() })
    }

    /// A client's text message.
    pub fn client_text(&mut self, client: ClientId, text: &str) -> Vec<Effect> {
        let msg = protocol::parse_client_text(text);
        self.client_message(client, msg)
    }

    /// A client's binary message (always refused: no capability needs one).
    pub fn client_binary(&mut self, client: ClientId, data: &[u8]) -> Vec<Effect> {
        let msg = protocol::parse_client_binary(data);
        self.client_message(client, msg)
    }

    fn client_message(&mut self, client: ClientId, msg: Result<ClientMessage, ProtocolError>) -> Vec<Effect> {
        let mut out = Vec::new();
        let refuse = |this: &mut Self, out: &mut Vec<Effect>, why: String| {
            if let Some(c) = this.clients.get_mut(&client) {
                c.counters.refused += 1;
            }
            out.push(Effect::Text { client, text: protocol::status(StatusLevel::Error, &why) });
        };
        match msg {
            Err(e) => refuse(self, &mut out, e.to_string()),
            Ok(ClientMessage::Unsupported { op }) => refuse(
                self,
                &mut out,
                format!("{op} is not supported: this server only streams topics (no capabilities)"),
            ),
            Ok(ClientMessage::Subscribe(subs)) => {
                for s in subs {
                    let Some(c) = self.clients.get(&client) else { break };
                    if c.subscriptions.contains_key(&s.id) {
                        refuse(self, &mut out, format!("subscription id {} is already in use", s.id));
                        continue;
                    }
                    if c.by_channel.contains_key(&s.channel_id) {
                        refuse(self, &mut out, format!("channel {} is already subscribed", s.channel_id));
                        continue;
                    }
                    let Some(st) = self.channels.get_mut(&s.channel_id) else {
                        refuse(self, &mut out, format!("channel {} is not advertised", s.channel_id));
                        continue;
                    };
                    st.subscribers += 1;
                    if st.subscribers == 1 {
                        out.push(Effect::StartTopic {
                            channel: s.channel_id,
                            topic: st.channel.topic.clone(),
                        });
                    }
                    if let Some(c) = self.clients.get_mut(&client) {
                        c.subscriptions.insert(s.id, s.channel_id);
                        c.by_channel.insert(s.channel_id, s.id);
                    }
                }
            }
            Ok(ClientMessage::Unsubscribe(ids)) => {
                for id in ids {
                    let channel = self.clients.get_mut(&client).and_then(|c| {
                        let ch = c.subscriptions.remove(&id)?;
                        c.by_channel.remove(&ch);
                        c.pending.remove(&ch);
                        Some(ch)
                    });
                    match channel {
                        Some(ch) => out.extend(self.release(ch)),
                        None => refuse(self, &mut out, format!("subscription {id} does not exist")),
                    }
                }
            }
        }
        out
    }

    /// A message arrived on `channel`: make it the pending one of every subscribed client (one
    /// shared buffer: the payload, up to a 9 MB cloud, is not copied per client). Returns the
    /// clients to wake.
    pub fn publish(&mut self, channel: ChannelId, log_time_ns: u64, payload: Arc<Vec<u8>>) -> Vec<ClientId> {
        let Some(st) = self.channels.get_mut(&channel) else { return Vec::new() };
        st.messages_in += 1;
        let mut wake = Vec::new();
        for (&id, c) in &mut self.clients {
            let Some(&subscription) = c.by_channel.get(&channel) else { continue };
            let p = Pending { subscription, log_time_ns, payload: payload.clone() };
            if c.pending.insert(channel, p).is_some() {
                c.counters.replaced += 1;
            }
            wake.push(id);
        }
        wake
    }

    /// The next frame for `client`, round-robin over its channels with a pending message.
    pub fn next_frame(&mut self, client: ClientId) -> Option<Vec<u8>> {
        let c = self.clients.get_mut(&client)?;
        let after = c.last_served;
        let next = c
            .pending
            .keys()
            .copied()
            .find(|&ch| after.is_none_or(|a| ch > a))
            .or_else(|| c.pending.keys().next().copied())?;
        let p = c.pending.remove(&next)?;
        c.last_served = Some(next);
        c.counters.frames_sent += 1;
        c.counters.bytes_sent += p.payload.len() as u64;
        Some(protocol::message_data(p.subscription, p.log_time_ns, &p.payload))
    }

    /// Connected clients with their names and counters.
    pub fn clients(&self) -> impl Iterator<Item = (ClientId, &str, &ClientCounters)> {
        self.clients.iter().map(|(&id, c)| (id, c.name.as_str(), &c.counters))
    }

    /// Advertised channels with their subscriber count and messages received.
    pub fn channels(&self) -> impl Iterator<Item = (&Channel, usize, u64)> {
        self.channels.values().map(|c| (&c.channel, c.subscribers, c.messages_in))
    }

    /// The channel of `topic`.
    pub fn channel_of(&self, topic: &str) -> Option<ChannelId> {
        self.by_topic.get(topic).copied()
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn spec(topic: &str) -> TopicSpec {
        TopicSpec { topic: topic.into(), type_name: "std_msgs/msg/Header".into(), schema_text: "x".into() }
    }

    fn sub(b: &mut Bridge, client: ClientId, id: u32, channel: u32) -> Vec<Effect> {
        b.client_text(
            client,
            &format!(r#"{{"op":"subscribe","subscriptions":[{{"id":{id},"channelId":{channel}}}]}}"#),
        )
    }

    #[test]
    fn a_topic_is_received_while_someone_subscribes() {
        let mut b = Bridge::new("t", "s", BTreeMap::new());
        b.add_topic(spec("/a")).unwrap();
        let (c1, first) = b.connect("one");
        assert_eq!(first.len(), 2, "serverInfo then advertise");
        let (c2, _) = b.connect("two");
        assert_eq!(sub(&mut b, c1, 0, 1), vec![Effect::StartTopic { channel: 1, topic: "/a".into() }]);
        assert!(sub(&mut b, c2, 5, 1).is_empty(), "already started");
        assert!(b.disconnect(c1).is_empty(), "c2 still subscribes");
        assert_eq!(
            b.client_text(c2, r#"{"op":"unsubscribe","subscriptionIds":[5]}"#),
            vec![Effect::StopTopic { channel: 1, topic: "/a".into() }]
        );
    }

    #[test]
    fn the_newest_message_wins_and_replacements_are_counted() {
        let mut b = Bridge::new("t", "s", BTreeMap::new());
        b.add_topic(spec("/a")).unwrap();
        let (c, _) = b.connect("slow");
        sub(&mut b, c, 9, 1);
        for i in 0..5u8 {
            assert_eq!(b.publish(1, u64::from(i), Arc::new(vec![i])), vec![c]);
        }
        let f = b.next_frame(c).unwrap();
        assert_eq!(f, protocol::message_data(9, 4, &[4]));
        assert!(b.next_frame(c).is_none());
        let (_, _, counters) = b.clients().next().unwrap();
        assert_eq!((counters.replaced, counters.frames_sent), (4, 1));
    }

    #[test]
    fn channels_take_turns() {
        let mut b = Bridge::new("t", "s", BTreeMap::new());
        for t in ["/big", "/small1", "/small2"] {
            b.add_topic(spec(t)).unwrap();
        }
        let (c, _) = b.connect("c");
        for ch in 1..=3 {
            sub(&mut b, c, ch, ch);
        }
        let mut served = Vec::new();
        for round in 0..3u64 {
            for ch in 1..=3 {
                b.publish(ch, round, Arc::new(vec![ch as u8]));
            }
            // the client takes one frame per round: every channel gets its turn
            served.push(b.next_frame(c).unwrap()[protocol::MESSAGE_DATA_HEADER_LEN]);
        }
        assert_eq!(served, vec![1, 2, 3]);
    }

    #[test]
    fn bad_requests_get_a_status_and_change_nothing() {
        let mut b = Bridge::new("t", "s", BTreeMap::new());
        b.add_topic(spec("/a")).unwrap();
        let (c, _) = b.connect("c");
        let e = sub(&mut b, c, 0, 42);
        assert!(
            matches!(&e[..], [Effect::Text { text, .. }] if text.contains("channel 42 is not advertised"))
        );
        sub(&mut b, c, 0, 1);
        let e = sub(&mut b, c, 0, 1);
        assert!(matches!(&e[..], [Effect::Text { text, .. }] if text.contains("already in use")));
        let e = b.client_binary(c, &[1, 2, 3]);
        assert!(matches!(&e[..], [Effect::Text { text, .. }] if text.contains("clientPublish")));
        let e = b.client_text(c, r#"{"op":"advertise","channels":[]}"#);
        assert!(matches!(&e[..], [Effect::Text { text, .. }] if text.contains("advertise is not supported")));
        assert_eq!(b.clients().next().unwrap().2.refused, 4);
        assert_eq!(b.publish(1, 0, Arc::new(vec![0u8])), vec![c], "the good subscription still works");
    }

    #[test]
    fn a_withdrawn_topic_is_unadvertised_and_stopped() {
        let mut b = Bridge::new("t", "s", BTreeMap::new());
        b.add_topic(spec("/a")).unwrap();
        let (c, _) = b.connect("c");
        sub(&mut b, c, 0, 1);
        b.publish(1, 0, Arc::new(vec![0u8]));
        let e = b.remove_topic("/a");
        assert_eq!(e[0], Effect::StopTopic { channel: 1, topic: "/a".into() });
        assert!(matches!(&e[1], Effect::Text { text, .. } if text.contains("unadvertise")));
        assert!(b.next_frame(c).is_none(), "its pending message is gone");
        let mut other = spec("/a");
        other.type_name = "sensor_msgs/msg/Image".into();
        b.add_topic(spec("/a")).unwrap();
        assert!(b.add_topic(other).unwrap_err().contains("advertised as std_msgs/msg/Header"));
    }
}

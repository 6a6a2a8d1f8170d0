//! Loopback pub/sub between two zenoh sessions (peer mode, multicast off, explicit endpoints):
//! typed delivery, attachment sequence numbers, matching status, graph tokens, and survival of
//! garbage samples published with plain zenoh on the same key.
#![allow(clippy::unwrap_used)] // tests: a panic is the failure report

use std::time::Duration;

use coax_msgs::coax_msgs::LensCommand;
use coax_msgs::sensor_msgs::{PointCloud2, PointField};
use coax_msgs::std_msgs::Header;
use coax_msgs::{RosMessage, topics};
use coax_wire::{Attachment, CommonArgs, Node, Qos, SubscriberCounters, TopicType};

const TIMEOUT: Duration = Duration::from_secs(10);

/// Every await goes through this so a hang fails the test instead of stalling CI.
macro_rules! t {
    ($fut:expr) => {
        tokio::time::timeout(TIMEOUT, $fut).await.expect(concat!("timed out: ", stringify!($fut)))
    };
}

/// An OS-chosen free port (bound then released), so parallel tests never collide.
fn free_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    l.local_addr().unwrap().port()
}

/// Args of a listening node and of a node connecting to it, on a test-specific domain.
fn args_pair(domain_id: u32) -> (CommonArgs, CommonArgs) {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let listen =
        CommonArgs { listen: vec![endpoint.clone()], domain_id: Some(domain_id), ..CommonArgs::default() };
    let connect = CommonArgs { connect: vec![endpoint], domain_id: Some(domain_id), ..CommonArgs::default() };
    (listen, connect)
}

async fn wait_until(what: &str, mut cond: impl FnMut() -> bool) {
    let deadline = tokio::time::Instant::now() + TIMEOUT;
    while !cond() {
        assert!(tokio::time::Instant::now() < deadline, "timed out waiting for {what}");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

/// Poll `liveliness().get` from `node` until every `expected` token is listed: declarations
/// propagate asynchronously, so a single query right after a declaration may miss it.
async fn wait_tokens(node: &Node, expected: &[&str]) {
    let pattern = format!("@ros2_lv/{}/**", node.domain_id());
    let deadline = tokio::time::Instant::now() + TIMEOUT;
    loop {
        let replies =
            t!(node.session().liveliness().get(pattern.clone()).timeout(Duration::from_secs(3))).unwrap();
        let mut keys = Vec::new();
        while let Ok(Ok(reply)) = tokio::time::timeout(TIMEOUT, replies.recv_async()).await {
            if let Ok(sample) = reply.result() {
                keys.push(sample.key_expr().as_str().to_owned());
            }
        }
        let missing: Vec<&&str> = expected.iter().filter(|e| !keys.iter().any(|k| k == **e)).collect();
        if missing.is_empty() {
            return;
        }
        assert!(tokio::time::Instant::now() < deadline, "tokens {missing:#?} not in {keys:#?}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

fn lens_command(i: u32) -> LensCommand {
    LensCommand {
        header: Header::new(1_700_000_000_000_000_000 + u64::from(i), "coax_link"),
        action: LensCommand::ACTION_HOLD_SUBRANGE,
        subrange: i as u8,
        power_dpt: 0.25 * f64::from(i),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn typed_delivery_sequence_matching_and_garbage() {
    let (listen, connect) = args_pair(41);
    let talker = t!(Node::open("talker", &listen)).unwrap();
    let publisher = t!(talker.publisher::<LensCommand>(topics::LENS_COMMAND, Qos::reliable(10))).unwrap();
    assert!(!publisher.is_matched(), "nobody subscribes yet");

    let listener = t!(Node::open("listener", &connect)).unwrap();
    let mut sub = t!(listener.subscriber::<LensCommand>(topics::LENS_COMMAND, Qos::reliable(10))).unwrap();
    assert_eq!(sub.key_expr(), publisher.raw().key_expr());
    wait_until("publisher matched", || publisher.is_matched()).await;

    for i in 1..=3 {
        let att = t!(publisher.publish_at(&lens_command(i), 5_000 + i64::from(i))).unwrap();
        assert_eq!(att.sequence_number, i64::from(i));
    }
    for i in 1..=3 {
        let got = t!(sub.recv()).unwrap();
        assert_eq!(got.msg, lens_command(i));
        assert_eq!(
            got.attachment,
            Attachment {
                sequence_number: i64::from(i),
                source_timestamp_ns: 5_000 + i64::from(i),
                source_gid: publisher.raw().gid()
            }
        );
    }

    // Garbage on the same key from plain zenoh: no attachment; a valid attachment over a payload
    // that is not a LensCommand; an attachment in a foreign format over a valid payload.
    let key = publisher.raw().key_expr().to_owned();
    let good_attachment =
        Attachment { sequence_number: 99, source_timestamp_ns: 1, source_gid: [7; 16] }.encode();
    let session = talker.session();
    t!(session.put(key.clone(), coax_msgs::encode(&lens_command(9)))).unwrap();
    t!(session.put(key.clone(), vec![0x00, 0x01, 0x00, 0x00, 0xde, 0xad]).attachment(good_attachment))
        .unwrap();
    t!(session.put(key.clone(), coax_msgs::encode(&lens_command(9))).attachment(vec![0u8; 12])).unwrap();
    t!(session.put(key.clone(), b"not cdr at all".to_vec()).attachment(good_attachment)).unwrap();
    // a foreign publisher whose samples 2 and 3 never arrive: counted as lost in transport
    for seq in [1, 4] {
        let att = Attachment { sequence_number: seq, source_timestamp_ns: 1, source_gid: [8; 16] }.encode();
        t!(session.put(key.clone(), coax_msgs::encode(&lens_command(20))).attachment(att)).unwrap();
    }
    for _ in 0..2 {
        assert_eq!(t!(sub.recv()).unwrap().msg, lens_command(20));
    }

    // the subscriber is still alive and the next valid sample comes through, with seq 4
    let att = t!(publisher.publish(&lens_command(4))).unwrap();
    let got = t!(sub.recv()).unwrap();
    assert_eq!(got.msg, lens_command(4));
    assert_eq!(got.attachment, att);
    assert_eq!(got.attachment.sequence_number, 4);
    assert_eq!(
        sub.counters(),
        SubscriberCounters {
            received: 6,
            dropped_no_attachment: 1,
            dropped_bad_attachment: 1,
            dropped_decode: 2,
            dropped_bad_key: 0,
            dropped_queue_full: 0,
            lost_in_transport: 2,
            // the foreign publisher [7; 16] sent sequence number 99 twice
            out_of_order: 1,
            publishers: 3,
        }
    );

    // graph: the listener's session sees the talker's NN and MP tokens, and its own MS token
    wait_tokens(
        &listener,
        &[
            talker.liveliness_token(),
            publisher.raw().liveliness_token(),
            listener.liveliness_token(),
            sub.liveliness_token(),
        ],
    )
    .await;
    assert!(
        publisher
            .raw()
            .liveliness_token()
            .starts_with(&format!("@ros2_lv/41/{}/0/1/MP/%/%/talker/%coax%lens%command/", talker.zid()))
    );
    assert!(publisher.raw().liveliness_token().ends_with("/::,10:,:,:,,"));

    // matching goes back to false when the only subscriber leaves
    t!(sub.close()).unwrap();
    wait_until("publisher unmatched", || !publisher.is_matched()).await;

    t!(publisher.close()).unwrap();
    t!(listener.close()).unwrap();
    t!(talker.close()).unwrap();
}

fn cloud() -> PointCloud2 {
    let fields = ["x", "y", "z", "rgb"]
        .iter()
        .enumerate()
        .map(|(i, n)| PointField {
            name: (*n).into(),
            offset: 4 * i as u32,
            datatype: PointField::FLOAT32,
            count: 1,
        })
        .collect();
    let mut data = Vec::new();
    for v in [1.0f32, 2.0, 3.0, 0.5, f32::NAN, f32::NAN, f32::NAN, 0.0] {
        data.extend_from_slice(&v.to_le_bytes());
    }
    PointCloud2 {
        header: Header::new(42, topics::FRAME_OPTICAL),
        height: 1,
        width: 2,
        fields,
        is_bigendian: false,
        point_step: 16,
        row_step: 32,
        data,
        is_dense: false,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn raw_subscriber_learns_topics_and_raw_publisher_feeds_typed_subscriber() {
    let (listen, connect) = args_pair(42);
    let camera = t!(Node::open("camera", &listen)).unwrap();
    let recorder = t!(Node::open("recorder", &connect)).unwrap();
    let mut raw_sub = t!(recorder.raw_subscriber("42/coax/**", Qos::reliable(100))).unwrap();

    let points = t!(camera.publisher::<PointCloud2>(topics::POINTS, Qos::sensor_data())).unwrap();
    let lens = t!(camera.publisher::<LensCommand>(topics::LENS_COMMAND, Qos::default())).unwrap();
    wait_until("raw subscriber matched", || points.is_matched() && lens.is_matched()).await;

    t!(points.publish_at(&cloud(), 11)).unwrap();
    t!(lens.publish_at(&lens_command(2), 12)).unwrap();
    // a sample under the pattern whose key is not a topic key is dropped and counted
    let att = Attachment { sequence_number: 1, source_timestamp_ns: 1, source_gid: [1; 16] }.encode();
    t!(camera.session().put("42/coax/junk", vec![0u8, 1, 0, 0]).attachment(att)).unwrap();
    t!(points.publish_at(&cloud(), 13)).unwrap();

    let mut got = Vec::new();
    for _ in 0..3 {
        got.push(t!(raw_sub.recv()).unwrap());
    }
    assert_eq!(got[0].key.topic, "/coax/points");
    assert_eq!(got[0].key.topic_type, TopicType::of::<PointCloud2>());
    assert_eq!(got[0].payload, coax_msgs::encode(&cloud()));
    assert_eq!((got[0].attachment.sequence_number, got[0].attachment.source_timestamp_ns), (1, 11));
    assert_eq!(got[1].key.topic, "/coax/lens/command");
    assert_eq!(got[1].key.topic_type.ros_name, LensCommand::type_info().ros_name);
    assert_eq!(got[1].payload, coax_msgs::encode(&lens_command(2)));
    assert_eq!(got[1].attachment.source_gid, lens.raw().gid());
    assert_eq!((got[2].attachment.sequence_number, got[2].attachment.source_timestamp_ns), (2, 13));
    let c = raw_sub.counters();
    assert_eq!((c.received, c.dropped_bad_key), (3, 1));

    // one MS token per topic seen, visible to the other session
    let mut tokens: Vec<String> = raw_sub.liveliness_tokens().into_iter().map(str::to_owned).collect();
    tokens.sort();
    assert_eq!(tokens.len(), 2);
    assert!(tokens.iter().all(|k| k.contains("/MS/%/%/recorder/")));
    let expected: Vec<&str> = tokens.iter().map(String::as_str).collect();
    wait_tokens(&camera, &expected).await;

    // bag play path: raw bytes + type strings on one side, typed subscriber on the other. The
    // raw subscriber goes first: it would match the player locally, and matching must mean the
    // remote typed subscriber is known.
    t!(raw_sub.close()).unwrap();
    let mut typed = t!(camera.subscriber::<PointCloud2>(topics::POINTS, Qos::reliable(10))).unwrap();
    let ty = TopicType::new(&got[0].key.topic_type.ros_name, &got[0].key.topic_type.type_hash).unwrap();
    let player = t!(recorder.raw_publisher(&got[0].key.topic, ty, Qos::reliable(10))).unwrap();
    wait_until("player matched", || player.is_matched()).await;
    let att = t!(player.publish_encoded_at(got[0].payload.clone(), 77)).unwrap();
    let back = t!(typed.recv()).unwrap();
    // NaN != NaN, so compare the wire bytes
    assert_eq!(coax_msgs::encode(&back.msg), coax_msgs::encode(&cloud()));
    assert_eq!(back.attachment, att);
    assert_eq!((att.sequence_number, att.source_timestamp_ns), (1, 77));

    t!(typed.close()).unwrap();
    t!(player.close()).unwrap();
    t!(points.close()).unwrap();
    t!(lens.close()).unwrap();
    t!(recorder.close()).unwrap();
    t!(camera.close()).unwrap();
}

/// A cloud of the live sensor's size (1024 × 544 points, 8.9 MB: zenoh fragments it over TCP) taken
/// undecoded: its header reads from the first bytes, the whole message decodes on demand, and a
/// payload that is not a cloud is an error at decode time, not a panic or a lost subscriber.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn undecoded_samples_give_the_header_first_and_the_body_on_demand() {
    let (listen, connect) = args_pair(44);
    let merger = t!(Node::open("merger", &listen)).unwrap();
    let monitor = t!(Node::open("monitor", &connect)).unwrap();
    let mut sub = t!(monitor.subscriber::<PointCloud2>(topics::POINTS, Qos::reliable(4))).unwrap();
    let points = t!(merger.publisher::<PointCloud2>(topics::POINTS, Qos::reliable(4))).unwrap();
    wait_until("publisher matched", || points.is_matched()).await;

    let mut big = cloud();
    (big.width, big.height, big.row_step) = (1024, 544, 1024 * 16);
    big.header = Header::new(1_700_000_000_123_456_789, topics::FRAME_OPTICAL);
    big.data = (0..1024 * 544 * 16).map(|i| (i % 251) as u8).collect();
    let att = t!(points.publish_at(&big, 5)).unwrap();
    let got = t!(sub.recv_undecoded()).unwrap();
    assert_eq!(got.attachment, att);
    assert_eq!(got.payload_len(), coax_msgs::encode(&big).len());
    assert_eq!(got.leading_header().unwrap(), big.header);
    assert_eq!(got.decode().unwrap(), big);
    let mut kept = vec![9u8; 3];
    got.copy_payload_into(&mut kept);
    assert_eq!(kept, coax_msgs::encode(&big), "the payload's bytes, nothing before them");

    let bad = Attachment { sequence_number: 1, source_timestamp_ns: 1, source_gid: [3; 16] }.encode();
    t!(merger.session().put(points.raw().key_expr().to_owned(), vec![0u8, 1, 0, 0, 7]).attachment(bad))
        .unwrap();
    let got = t!(sub.recv_undecoded()).unwrap();
    assert!(got.leading_header().is_err());
    assert!(got.decode().is_err());
    assert_eq!(sub.counters().received, 2);

    t!(sub.close()).unwrap();
    t!(points.close()).unwrap();
    t!(monitor.close()).unwrap();
    t!(merger.close()).unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn transient_local_is_refused_and_bad_names_are_errors() {
    let args = CommonArgs {
        listen: vec![format!("tcp/127.0.0.1:{}", free_port())],
        domain_id: Some(43),
        ..CommonArgs::default()
    };
    assert!(t!(Node::open("bad-name", &args)).is_err());
    let node = t!(Node::open("lonely", &args)).unwrap();
    let latched = Qos { durability: coax_wire::Durability::TransientLocal, ..Qos::reliable(1) };
    assert!(matches!(
        t!(node.publisher::<LensCommand>("/coax/x", latched)),
        Err(coax_wire::WireError::UnsupportedQos { .. })
    ));
    assert!(matches!(
        t!(node.subscriber::<LensCommand>("coax//x", Qos::default())),
        Err(coax_wire::WireError::InvalidName { .. })
    ));
    t!(node.close()).unwrap();
}

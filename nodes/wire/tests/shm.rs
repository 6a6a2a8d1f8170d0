//! Shared memory between two sessions on this host, and the loud fallback when its pool is
//! full: a subscriber that keeps its samples keeps their shared buffers, zenoh then copies the
//! next large messages onto the link without a word, and the publisher's diagnostics say so,
//! naming the node it copied to.
#![allow(clippy::unwrap_used)] // tests: a panic is the failure report

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use coax_wire::diag::Status;
use coax_wire::drops::LargePuts;
use coax_wire::{CommonArgs, Node};

fn free_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    l.local_addr().unwrap().port()
}

/// A raw frame's size (2048 × 1088 × 2 bytes).
const FRAME_BYTES: usize = 2048 * 1088 * 2;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_pool_falls_back_to_copies_and_the_publisher_says_so() {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    // 8 MiB holds one 4.46 MB frame, not two
    let publisher = CommonArgs {
        listen: vec![endpoint.clone()],
        domain_id: Some(61),
        shm_pool_mib: Some(8),
        ..CommonArgs::default()
    };
    let subscriber = CommonArgs {
        connect: vec![endpoint],
        domain_id: Some(61),
        shm_pool_mib: Some(8),
        ..CommonArgs::default()
    };
    let pub_node = Node::open("shm_publisher", &publisher).await.unwrap();
    let sub_node = Node::open("shm_subscriber", &subscriber).await.unwrap();
    let watch = pub_node.watch_drops();
    let kept: Arc<Mutex<Vec<zenoh::sample::Sample>>> = Arc::default();
    let keep = Arc::new(AtomicBool::new(true));
    let received = Arc::new(Mutex::new(0usize));
    let probed = Arc::new(AtomicBool::new(false));
    let (k, kf, r, pr) = (kept.clone(), keep.clone(), received.clone(), probed.clone());
    let _sub = sub_node
        .session()
        .declare_subscriber("coax_test/big")
        .callback(move |s| {
            // a one-byte probe says the route is up; it is far below the large-message size
            if s.payload().len() < 1024 {
                pr.store(true, Ordering::SeqCst);
                return;
            }
            *r.lock().unwrap() += 1;
            if kf.load(Ordering::SeqCst) {
                k.lock().unwrap().push(s);
            }
        })
        .await
        .unwrap();
    // the first frame must not go out before the subscriber's declaration has reached the
    // publisher (a loaded machine takes longer than any fixed wait): probe until one arrives
    let deadline = tokio::time::Instant::now() + Duration::from_secs(15);
    while !probed.load(Ordering::SeqCst) {
        assert!(tokio::time::Instant::now() < deadline, "the subscriber never received a probe");
        pub_node.session().put("coax_test/big", vec![0u8]).await.unwrap();
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let send = |n: usize| {
        let session = pub_node.session().clone();
        async move {
            for _ in 0..n {
                session.put("coax_test/big", vec![7u8; FRAME_BYTES]).await.unwrap();
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        }
    };
    let wait_for = |what: &'static str, cond: Box<dyn Fn(&LargePuts) -> bool + Send>| {
        let watch = watch.clone();
        async move {
            let deadline = tokio::time::Instant::now() + Duration::from_secs(15);
            loop {
                let d = watch.latest();
                let p = d.large_puts.values().copied().next().unwrap_or_default();
                if cond(&p) {
                    return d;
                }
                assert!(tokio::time::Instant::now() < deadline, "{what}: {:?}", d.large_puts);
                tokio::time::sleep(Duration::from_millis(200)).await;
            }
        }
    };

    // the subscriber keeps every frame: the first one fills the pool, the next five are copied
    send(6).await;
    let d = wait_for("six frames counted", Box::new(|p| p.shared + p.copied >= 6)).await;
    assert_eq!(*received.lock().unwrap(), 6, "every frame arrives, shared or copied");
    let p = d.large_puts.values().copied().next().unwrap();
    assert_eq!((p.shared, p.copied), (1, 5), "{:?}", d.large_puts);
    assert_eq!(d.shm_pool_mib, Some(8));
    let status = Status::new("shm_publisher", "").transport(&d).build();
    assert_eq!(status.level, coax_msgs::diagnostic_msgs::DiagnosticStatus::WARN, "{status:?}");
    assert!(
        status.message.contains("fell back to copying")
            && status.message.contains("5 of 6")
            && status.message.contains("shm_subscriber ("),
        "{}",
        status.message
    );
    let value = |k: &str| status.values.iter().find(|v| v.key == k).map(|v| v.value.clone());
    assert_eq!(value("transport_large_puts_copied").as_deref(), Some("5"));

    // once it lets them go, the pool is reused: frames go through shared memory again
    keep.store(false, Ordering::SeqCst);
    kept.lock().unwrap().clear();
    tokio::time::sleep(Duration::from_millis(300)).await;
    send(3).await;
    let d = wait_for("three more frames counted", Box::new(|p| p.shared + p.copied >= 9)).await;
    let p = d.large_puts.values().copied().next().unwrap();
    assert_eq!((p.shared, p.copied), (4, 5), "the freed pool takes the next frames: {:?}", d.large_puts);
}

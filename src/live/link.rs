//! The MAVLink link to the autopilot (rust-mavlink, MAVLink 2, common message set).
//!
//! A reader thread receives every message, counts what it cannot use, and hands the rest to
//! the live loop through a channel, stamped with the host's `CLOCK_MONOTONIC` at receipt;
//! the loop ([`super::run`]) turns them into the chain's events. Sending (the requests,
//! `TIMESYNC`, `HEARTBEAT`, `LANDING_TARGET`) happens on the loop's thread.
//!
//! Counted, never fatal: frames lost (gaps in a sender's sequence numbers: frames dropped
//! by the parser for a bad CRC or an id outside the common set, and frames lost in
//! transport), messages the parser refuses (bad enum value, oversized payload) and read
//! errors of the transport.

use super::landing_target::LandingTarget;
use crossbeam_channel::{Receiver, Sender};
use mavlink::dialects::common::{self as mav, MavMessage};
use mavlink::error::MessageReadError;
use mavlink::{MavConnection, MavHeader, MavlinkVersion};
use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

/// tagloop's component id on the link: `MAV_COMP_ID_ONBOARD_COMPUTER`.
pub const COMPONENT_ID: u8 = 191;
/// The autopilot component the requests go to: `MAV_COMP_ID_AUTOPILOT1`.
pub const AUTOPILOT_COMPONENT: u8 = 1;

/// Messages whose rate tagloop requests (`MAV_CMD_SET_MESSAGE_INTERVAL`), with the interval,
/// us: the IMU at 200 Hz, attitude and local position at 50 Hz, the range finder at 20 Hz.
pub const REQUESTED_INTERVALS_US: [(u32, f32); 4] = [
    (105, 5_000.0),
    (31, 20_000.0),
    (32, 20_000.0),
    (132, 50_000.0),
];

/// Errors opening the link.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// The address is not one of the accepted forms.
    #[error("--mavlink {addr}: {reason}")]
    Address {
        /// The argument.
        addr: String,
        /// Why.
        reason: String,
    },
    /// The transport cannot be opened (port in use, no such device, refused).
    #[error("--mavlink {addr}: {source}")]
    Open {
        /// The argument.
        addr: String,
        /// The I/O error.
        source: std::io::Error,
    },
}

/// Checks a `--mavlink` address: `udpin:HOST:PORT`, `udpout:HOST:PORT`, `tcpin:HOST:PORT`,
/// `tcpout:HOST:PORT` or `serial:DEV:BAUD`.
pub fn check_address(addr: &str) -> Result<(), LinkError> {
    let bad = |reason: &str| LinkError::Address {
        addr: addr.into(),
        reason: reason.into(),
    };
    let (proto, rest) = addr
        .split_once(':')
        .ok_or_else(|| bad("expected udpin:HOST:PORT, udpout:HOST:PORT, tcpin:HOST:PORT, tcpout:HOST:PORT or serial:DEV:BAUD"))?;
    let (host, last) = rest
        .rsplit_once(':')
        .ok_or_else(|| bad("missing the :PORT (or :BAUD for serial)"))?;
    if host.is_empty() {
        return Err(bad("missing the host (or device)"));
    }
    match proto {
        "udpin" | "udpout" | "tcpin" | "tcpout" => {
            last.parse::<u16>()
                .ok()
                .filter(|&p| p > 0)
                .ok_or_else(|| bad("the port must be an integer in [1, 65535]"))?;
        }
        "serial" => {
            last.parse::<u32>()
                .ok()
                .filter(|&b| (300..=12_000_000).contains(&b))
                .ok_or_else(|| bad("the baud rate must be an integer in [300, 12000000]"))?;
        }
        _ => {
            return Err(bad(
                "the protocol must be udpin, udpout, tcpin, tcpout or serial",
            ))
        }
    }
    Ok(())
}

/// Counters of the link, shared with the reader thread.
#[derive(Debug, Default)]
pub struct LinkCounters {
    /// Messages received and parsed.
    pub received: AtomicU64,
    /// Frames missing from the senders' sequence numbers (bad CRC, unknown id, lost).
    pub frames_lost: AtomicU64,
    /// Messages the parser refused (bad enum value, oversized payload, unknown id).
    pub parse_errors: AtomicU64,
    /// Transport read errors (the reader keeps reading).
    pub read_errors: AtomicU64,
}

/// A snapshot of [`LinkCounters`] and the loop's own counts, for reports.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct LinkStats {
    /// Messages received and parsed.
    pub received: u64,
    /// Frames missing from the senders' sequence numbers (bad CRC, unknown id, lost).
    pub frames_lost: u64,
    /// Messages the parser refused.
    pub parse_errors: u64,
    /// Transport read errors.
    pub read_errors: u64,
    /// Parsed messages tagloop has no use for.
    pub ignored: u64,
    /// IMU samples (`HIGHRES_IMU`, `SCALED_IMU`, `RAW_IMU`).
    pub imu: u64,
    /// `ATTITUDE_QUATERNION` messages.
    pub attitude: u64,
    /// `LOCAL_POSITION_NED` messages.
    pub local_position: u64,
    /// `DISTANCE_SENSOR` readings (downward-facing).
    pub range: u64,
    /// `TIMESYNC` replies accepted by the filter.
    pub timesync_replies: u64,
    /// Samples stamped at receipt because their autopilot stamp did not map near it (no
    /// time sync yet, or a clock on another base).
    pub stamped_at_receipt: u64,
    /// `LANDING_TARGET` messages sent.
    pub landing_targets_sent: u64,
    /// Sends that failed (no peer yet, connection closed).
    pub send_errors: u64,
}

/// One received message with its receipt time (host `CLOCK_MONOTONIC`, ns).
pub struct Received {
    /// Receipt time, ns.
    pub t_host_ns: u64,
    /// The MAVLink header.
    pub header: MavHeader,
    /// The message.
    pub msg: MavMessage,
}

/// The open link.
pub struct Link {
    conn: Arc<mavlink::Connection<MavMessage>>,
    rx: Receiver<Received>,
    counters: Arc<LinkCounters>,
    /// The autopilot's system id (from its heartbeat; 1 until one arrives).
    pub autopilot_sysid: u8,
    /// Sends that failed.
    pub send_errors: u64,
    /// `LANDING_TARGET` messages sent.
    pub landing_targets_sent: u64,
}

fn reader(
    conn: Arc<mavlink::Connection<MavMessage>>,
    tx: Sender<Received>,
    counters: Arc<LinkCounters>,
) {
    let mut last_seq: HashMap<(u32, u8), u8> = HashMap::new();
    loop {
        match conn.recv() {
            Ok((header, msg)) => {
                let t_host_ns = super::camera::host_monotonic_ns();
                counters.received.fetch_add(1, Ordering::Relaxed);
                let key = (header.system_id, header.component_id);
                if let Some(prev) = last_seq.insert(key, header.sequence) {
                    let gap = header.sequence.wrapping_sub(prev).wrapping_sub(1);
                    // A gap over half the sequence space is a sender restart, not a loss.
                    if gap < 128 {
                        counters
                            .frames_lost
                            .fetch_add(gap as u64, Ordering::Relaxed);
                    }
                }
                if tx
                    .send(Received {
                        t_host_ns,
                        header,
                        msg,
                    })
                    .is_err()
                {
                    return;
                }
            }
            Err(MessageReadError::Parse(_)) => {
                counters.parse_errors.fetch_add(1, Ordering::Relaxed);
            }
            Err(MessageReadError::Io(e)) => {
                counters.read_errors.fetch_add(1, Ordering::Relaxed);
                if tx.is_empty()
                    && matches!(
                        e.kind(),
                        std::io::ErrorKind::UnexpectedEof
                            | std::io::ErrorKind::ConnectionReset
                            | std::io::ErrorKind::BrokenPipe
                    )
                {
                    // A closed TCP peer or serial device: back off instead of spinning.
                    std::thread::sleep(std::time::Duration::from_millis(100));
                }
            }
        }
    }
}

impl Link {
    /// Opens `addr` (checked by [`check_address`]) and starts the reader thread. `tcpin`
    /// waits here for the autopilot to connect.
    pub fn open(addr: &str) -> Result<Self, LinkError> {
        check_address(addr)?;
        let mut conn = mavlink::connect::<MavMessage>(addr).map_err(|source| LinkError::Open {
            addr: addr.into(),
            source,
        })?;
        conn.set_protocol_version(MavlinkVersion::V2);
        // Autopilots that speak MAVLink 1 until they hear MAVLink 2 are still read.
        conn.set_allow_recv_any_version(true);
        let conn = Arc::new(conn);
        let (tx, rx) = crossbeam_channel::unbounded();
        let counters = Arc::new(LinkCounters::default());
        {
            let (c, k) = (Arc::clone(&conn), Arc::clone(&counters));
            std::thread::Builder::new()
                .name("mavlink-rx".into())
                .spawn(move || reader(c, tx, k))
                .map_err(|source| LinkError::Open {
                    addr: addr.into(),
                    source,
                })?;
        }
        Ok(Self {
            conn,
            rx,
            counters,
            autopilot_sysid: 1,
            send_errors: 0,
            landing_targets_sent: 0,
        })
    }

    /// Every message received so far, oldest first.
    pub fn drain(&self) -> impl Iterator<Item = Received> + '_ {
        self.rx.try_iter()
    }

    /// The reader thread's counters now.
    pub fn counters(&self) -> &LinkCounters {
        &self.counters
    }

    fn header(&self) -> MavHeader {
        MavHeader {
            system_id: u32::from(self.autopilot_sysid),
            component_id: COMPONENT_ID,
            sequence: 0,
        }
    }

    fn send(&mut self, msg: &MavMessage) -> bool {
        let h = self.header();
        match self.conn.send(&h, msg) {
            Ok(n) if n > 0 => true,
            _ => {
                self.send_errors += 1;
                false
            }
        }
    }

    /// A `HEARTBEAT` as an onboard controller (routers forward to components they hear);
    /// `false` when it could not be sent (no peer yet).
    pub fn send_heartbeat(&mut self) -> bool {
        let hb = MavMessage::HEARTBEAT(mav::HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: mav::MavType::MAV_TYPE_ONBOARD_CONTROLLER,
            autopilot: mav::MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: mav::MavModeFlag::empty(),
            system_status: mav::MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        });
        self.send(&hb)
    }

    /// Requests the IMU, attitude, local position and range rates
    /// ([`REQUESTED_INTERVALS_US`]) with `MAV_CMD_SET_MESSAGE_INTERVAL`; `false` when a
    /// request could not be sent.
    pub fn request_rates(&mut self) -> bool {
        let mut all = true;
        for (id, us) in REQUESTED_INTERVALS_US {
            let cmd = MavMessage::COMMAND_LONG(mav::COMMAND_LONG_DATA {
                param1: id as f32,
                param2: us,
                param3: 0.0,
                param4: 0.0,
                param5: 0.0,
                param6: 0.0,
                param7: 0.0,
                command: mav::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                target_system: self.autopilot_sysid,
                target_component: AUTOPILOT_COMPONENT,
                confirmation: 0,
            });
            all &= self.send(&cmd);
        }
        all
    }

    /// A `TIMESYNC` request stamped `host_ns`; `false` when it could not be sent.
    pub fn send_timesync_request(&mut self, host_ns: u64) -> bool {
        let m = MavMessage::TIMESYNC(mav::TIMESYNC_DATA {
            tc1: 0,
            ts1: host_ns as i64,
            target_system: self.autopilot_sysid,
            target_component: AUTOPILOT_COMPONENT,
        });
        self.send(&m)
    }

    /// Sends one `LANDING_TARGET`; `false` when it could not be sent.
    pub fn send_landing_target(&mut self, t: &LandingTarget) -> bool {
        let m = MavMessage::LANDING_TARGET(mav::LANDING_TARGET_DATA {
            time_usec: t.time_usec,
            angle_x: t.angle_x,
            angle_y: t.angle_y,
            distance: t.distance,
            size_x: t.size_x,
            size_y: t.size_y,
            target_num: t.target_num,
            frame: if t.frame == super::landing_target::MAV_FRAME_LOCAL_NED {
                mav::MavFrame::MAV_FRAME_LOCAL_NED
            } else {
                mav::MavFrame::MAV_FRAME_BODY_FRD
            },
            x: t.x,
            y: t.y,
            z: t.z,
            q: t.q,
            mavtype: mav::LandingTargetType::LANDING_TARGET_TYPE_VISION_FIDUCIAL,
            position_valid: if t.position_valid {
                mav::MavBool::MAV_BOOL_TRUE
            } else {
                mav::MavBool::MAV_BOOL_FALSE
            },
        });
        let ok = self.send(&m);
        if ok {
            self.landing_targets_sent += 1;
        }
        ok
    }
}

/*
 * evsil.h: a client library for the evsil SIL bench, C99, libc only (one
 * header, one source: evsil.c).
 *
 *  - the bus: python-can's udp_multicast format (msgpack datagrams on a
 *    loopback multicast group) and Linux SocketCAN;
 *  - little-endian (Intel) signal packing as the DBC defines it;
 *  - E2E (CRC-8-SAE-J1850 over the data ID and the payload, 4-bit alive
 *    counter) and SecOC (AES-128-CMAC truncated to 24 bits, 8-bit truncated
 *    freshness) as evsil's plant checks them;
 *  - the bench protocol in lockstep (docs/protocol.md) and a 10 ms real-time
 *    loop: the user writes one tick function;
 *  - the node report (JSON, as evsil's nodes write it) at the end, to --report
 *    FILE / EVSIL_REPORT.
 *
 * See docs/byoc/c.md and examples/vcu-c/vcu.c.
 */
#ifndef EVSIL_H
#define EVSIL_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/* ---- frames and the bus ------------------------------------------------ */

typedef struct {
    uint32_t id;      /* 11-bit (or 29-bit with extended) identifier */
    bool extended;
    uint8_t len;      /* 0..8 */
    uint8_t data[8];
} evsil_frame;

typedef struct {
    int kind;         /* 1 UDP, 2 SocketCAN */
    int rx_fd, tx_fd;
    uint32_t group;   /* UDP: group address, network order */
    uint16_t port;    /* UDP: port, host order */
    uint32_t own_addr;/* UDP: the send socket's address and port (its echoes are dropped) */
    uint16_t own_port;
    double last_stamp;/* UDP: the stamp of the last frame sent, s (each later than the one before) */
    char desc[96];
    /* Counts since evsil_bus_open (the node report's frames_sent, frames_received, bus_stats): */
    uint64_t tx_frames;   /* frames sent */
    uint64_t tx_errors;   /* frames refused: by the socket, or by evsil_bus_send (len above 8, ID too long) */
    uint64_t rx_frames;   /* frames received from other senders (evsil_bus_recv returned 1) */
    uint64_t rx_skipped;  /* datagrams that were not classic CAN data frames, and remote/error frames */
    uint64_t own_echoes;  /* UDP: this bus's own frames looped back, dropped */
    uint32_t rx_addr;     /* UDP: who sent the frame evsil_bus_recv returned last (address, network order; */
    uint16_t rx_port;     /*      port, host order); 0 on SocketCAN, whose frames name no sender */
} evsil_bus;

/* Opens "udp", "udp:GROUP", "udp:GROUP:PORT" (loopback only, TTL 0; "@127.0.0.1", or another
 * 127.x.y.z, may follow, as evsil writes it: another interface's address is refused) or
 * "socketcan:IFACE". Returns 0, or -1 with a message in err. */
int evsil_bus_open(evsil_bus *bus, const char *url, char *err, size_t errlen);
void evsil_bus_close(evsil_bus *bus);
/* Sends one frame: 0, or -1 (errno set; counted in tx_errors). A frame with len above 8, or an ID
 * beyond 11 bits (29 with extended), is refused (EINVAL): classic CAN only. */
int evsil_bus_send(evsil_bus *bus, const evsil_frame *f);
/* Waits up to timeout_ms (0: no wait; negative: for ever) for one frame: 1 got one, 0 none, -1 error.
 * This bus's own UDP echoes and datagrams that are not classic CAN frames are skipped (counted), and
 * it returns 0 once the timeout has passed whatever keeps arriving. */
int evsil_bus_recv(evsil_bus *bus, evsil_frame *f, int timeout_ms);

/* ---- signals (little-endian / Intel, as in dbc/evsil.dbc) --------------- */

uint64_t evsil_get_raw(const uint8_t *data, unsigned start, unsigned len);
int64_t evsil_get_signed(const uint8_t *data, unsigned start, unsigned len);
void evsil_set_raw(uint8_t *data, unsigned start, unsigned len, uint64_t raw);
/* Physical value -> raw counts (round to nearest, saturate into [min, max]). */
int64_t evsil_to_raw(double value, double factor, double offset, double min, double max);

/* ---- E2E ----------------------------------------------------------------- */

/* CRC-8-SAE-J1850 (poly 0x1D, init 0xFF, xor-out 0xFF). */
uint8_t evsil_crc8(const uint8_t *data, size_t len);
/* The E2E CRC of a frame: over the 16-bit data ID (the CAN ID, high byte
 * first), then every payload byte but byte 0. Returns 0..255, or -1 for
 * len above 8 (not a classic CAN payload: refused, nothing read). */
int evsil_e2e_crc(uint32_t can_id, const uint8_t *data, uint8_t len);
/* Counter 0..14 into bits 8..11 (the caller keeps it), then the CRC. */
void evsil_e2e_set_counter(evsil_frame *f, uint8_t counter);
/* Writes the CRC into byte 0: 0, or -1 for len above 8 (the frame is left as it was). */
int evsil_e2e_seal(evsil_frame *f);
/* True for a frame of 2..8 bytes whose byte 0 is its CRC. */
bool evsil_e2e_ok(const evsil_frame *f);

/* ---- SecOC --------------------------------------------------------------- */

void evsil_aes128_encrypt(const uint8_t key[16], const uint8_t in[16], uint8_t out[16]);
void evsil_aes_cmac(const uint8_t key[16], const uint8_t *msg, size_t len, uint8_t mac[16]);
/* The insecure default key of a message (ASCII "EVSIL-TEST-KEY" + the CAN ID, 16-bit BE). */
void evsil_secoc_default_key(uint32_t can_id, uint8_t key[16]);
/* The truncated (24-bit) MAC over DataID (16-bit BE) || payload || FV (64-bit BE). */
void evsil_secoc_mac(const uint8_t key[16], uint16_t data_id, const uint8_t *payload, size_t n,
                     uint64_t fv, uint8_t mac3[3]);

typedef struct {
    bool enabled;
    uint8_t key_motor[16], key_brake[16], key_status[16];
    uint64_t fv_motor, fv_brake, fv_status; /* last freshness value sent */
    uint8_t auth_counter;                   /* E2E counter of VCU_StatusAuth */
} evsil_secoc;

/* Keys from the file EVSIL_SECOC_KEYS names (docs/secoc.md: `MESSAGE = HEX` lines, read as evsil's
 * nodes read them), else the insecure defaults; enabled unless EVSIL_SECOC=0 (or built with
 * -DEVSIL_SECOC_DEFAULT=0 and EVSIL_SECOC unset). Returns 0, or -1 with a message in err (a key file
 * the nodes would refuse: the reason, the file and the line; no key printed). */
int evsil_secoc_init(evsil_secoc *s, char *err, size_t errlen);

/* ---- the VCU's frames ---------------------------------------------------- */

#define EVSIL_ID_VCU_MOTOR_CMD 0x0A0u
#define EVSIL_ID_VCU_BRAKE_CMD 0x0A1u
#define EVSIL_ID_VCU_STATUS 0x0A2u
#define EVSIL_ID_VCU_STATUS_AUTH 0x0A3u
#define EVSIL_ID_MCU_STATE 0x120u
#define EVSIL_ID_BMS_STATE 0x130u
#define EVSIL_ID_ESC_STATE 0x140u
#define EVSIL_ID_SIL_TICK 0x700u
#define EVSIL_ID_SIL_TICK_ACK 0x701u

typedef struct {
    uint8_t motor, brake, status;  /* E2E alive counters, 0..14 */
    evsil_secoc secoc;
} evsil_vcu_tx;

/* Counters at 0 and evsil_secoc_init: 0, or -1 with a message in err. */
int evsil_vcu_tx_init(evsil_vcu_tx *t, char *err, size_t errlen);
/* Builds the VCU's frames of one tick, E2E (and SecOC) protected, into out
 * (room for 4): VCU_MotorCmd, VCU_BrakeCmd, VCU_Status[, VCU_StatusAuth].
 * mode: 0 STANDBY 1 DRIVE 2 REGEN 3 SAFE_OFF; state: 0 INIT .. 4 SAFE.
 * Returns the number of frames. */
int evsil_vcu_frames(evsil_vcu_tx *t, int mode, double torque_nm, double hyd_brake_nm, int state,
                     double throttle_pct, double brake_pct, double target_kmh, evsil_frame *out);

/* ---- running a node ------------------------------------------------------ */

/* One tick: index (10 ms each), the plant's frames of the tick (lockstep:
 * exactly those its SIL_Tick announced; real time: those received since the
 * last tick), room for max_out frames. Returns how many it put in out. */
typedef int (*evsil_tick_fn)(void *user, uint64_t index, const evsil_frame *in, int n_in,
                             evsil_frame *out, int max_out);

/* p50 / p99 / max of a distribution, us (count 0: none). */
typedef struct { double p50, p99, max; uint64_t count; } evsil_percentiles;

/* What a run counted: the node report's fields (docs/byoc/c.md, docs/report.md). */
typedef struct {
    uint64_t ticks;                  /* tick() calls */
    double sim_time_s;               /* scenario time of the last tick, s */
    uint64_t frames_sent;            /* every frame sent (the bus's tx_frames: start-up announcements,
                                      * SIL_TickAck and the tick's frames) */
    uint64_t hello_sent;             /* of them, lockstep start-up announcements (SIL_TickAck 0xFFFFFFFF) */
    uint64_t send_errors, frames_received;
    uint64_t foreign_frames;         /* protocol frames of another session, or that do not decode; lockstep on
                                      * UDP: the plant's IDs and SIL_Tick from a sender other than the plant
                                      * (whose address its first SIL_Tick accepted fixes) */
    uint64_t stray_markers;          /* lockstep: SIL_Tick of this session out of sequence */
    uint64_t stale_frames;           /* lockstep: plant-ID frames beyond the newest TickFrames when a SIL_Tick
                                      * came (late frames of an earlier tick, another sender's where the bus
                                      * names none), dropped: a tick takes only its own */
    uint64_t rx_ignored;             /* frames that are not the plant's (other IDs), dropped */
    uint64_t rx_overflow;            /* plant frames dropped: more than 256 waiting (the oldest go) */
    uint64_t lockstep_missing_frames;/* announced frames that did not come within 250 ms */
    uint64_t deadline_misses;        /* real time: tick periods skipped (a wake-up 25 ms late skips 2) */
    uint64_t overruns;               /* real time: tick() calls (with their sends) of 10 ms or more */
    uint64_t e2e_rejected;           /* the tick function's to count: frames it rejected (bad CRC, ...) */
    evsil_percentiles tick_lateness_us; /* real time: wake-up lateness against each deadline */
    evsil_percentiles tick_work_us;  /* tick() and its sends */
    char exit_reason[160];           /* "scenario end", "signal", "max ticks", or the error */
} evsil_run_stats;

typedef struct {
    uint16_t session;     /* EVSIL_SESSION / --session */
    double peer_timeout_s;/* lockstep: give up when the plant's markers stop this long (10) */
    double start_timeout_s;/* lockstep: wait this long for the first SIL_Tick (30) */
    uint64_t max_ticks;   /* real time: stop after this many ticks (0: until SIGTERM/TickEnd) */
    const char *report_path; /* EVSIL_REPORT / --report: write the node report (JSON) here at the end
                              * (NULL: none) */
    evsil_run_stats *stats;  /* optional: where the run counts (zeroed at its start; the tick function
                              * may add to e2e_rejected); NULL: internal */
} evsil_run_opts;

/* session from EVSIL_SESSION, report_path from EVSIL_REPORT, the timeouts' defaults. */
void evsil_run_opts_default(evsil_run_opts *o);
/* Then the node arguments evsil run passes: `--session HEX` and `--report FILE` (other arguments
 * are left alone, for the program to read or ignore). */
void evsil_run_opts_args(evsil_run_opts *o, int argc, char **argv);
/* When EVSIL_LAUNCHER_PID is set (evsil run starts the program), ties this process to that launcher: the
 * kernel sends SIGTERM when it goes, even SIGKILLed (Linux: PR_SET_PDEATHSIG), so a real-time controller
 * does not go on commanding the bus. Returns 0, or -1 with a message in err when the launcher is already
 * gone (the parent is another process that does not descend from it). A program started through a wrapper
 * (the launcher is a grandparent) is warned on stderr that it dies with the wrapper instead. Both run
 * functions call it; a program with its own loop may too. Unset: nothing is done. */
int evsil_die_with_launcher(char *err, size_t errlen);
/* Runs as the lockstep follower (the VCU) until the plant's last tick.
 * Returns 0 at the scenario's end or on SIGTERM/SIGINT (also the one sent when evsil run dies: see
 * evsil_die_with_launcher), 1 on a timeout or a bus error, 2 when the evsil run that started it is already gone.
 * At the end (every way out) it prints its counts on stderr and writes the report if asked. */
int evsil_run_lockstep(evsil_bus *bus, const evsil_run_opts *o, evsil_tick_fn tick, void *user);
/* Runs every 10 ms of CLOCK_MONOTONIC until SIGTERM/SIGINT (evsil run's death included), the plant's TickEnd,
 * or max_ticks; returns as evsil_run_lockstep does.
 * Each period first takes the frames already queued, without waiting, so a tick() that takes 10 ms
 * or more still sees new plant frames (late periods are skipped: deadline_misses, overruns). */
int evsil_run_realtime(evsil_bus *bus, const evsil_run_opts *o, evsil_tick_fn tick, void *user);
/* Writes a node report (the JSON of evsil's nodes: node "vcu", mode "lockstep"|"realtime", bus,
 * ticks, sim_time_s, frames_sent, frames_received, ..., exit_reason): 0, or -1 (errno). */
int evsil_write_report(const char *path, const char *mode, const evsil_bus *bus, const evsil_run_stats *s);

#ifdef __cplusplus
}
#endif
#endif

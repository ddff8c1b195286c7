/* evsil.c: see evsil.h. C99 + POSIX sockets; libc only. */
#define _GNU_SOURCE
#include "evsil.h"

#include <arpa/inet.h>
#include <errno.h>
#include <math.h>
#include <net/if.h>
#include <netinet/in.h>
#include <poll.h>
#include <signal.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/ioctl.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>
#ifdef __linux__
#include <linux/can.h>
#include <linux/can/raw.h>
#include <sys/prctl.h>
#endif

#ifndef EVSIL_SECOC_DEFAULT
#define EVSIL_SECOC_DEFAULT 1
#endif

enum { KIND_UDP = 1, KIND_CAN = 2 };

static int64_t mono_ns(void);

/* ---- the bus --------------------------------------------------------------- */

static void set_err(char *err, size_t n, const char *what) {
    if (err && n) snprintf(err, n, "%s: %s", what, strerror(errno));
}

/* spec: what follows "udp:", [GROUP][:PORT][@ADDR] as evsil's URLs have it (dbc/bus/src/url.rs). ADDR names
 * the interface; this library sends on loopback only, so only a loopback address (127.0.0.0/8) is taken. */
static int parse_udp_spec(const char *spec, struct in_addr *group, unsigned *port, char *err, size_t errlen) {
    char tmp[128];
    if (strlen(spec) >= sizeof tmp) {
        snprintf(err, errlen, "udp:%.40s...: too long for a bus URL (udp[:GROUP[:PORT]][@127.0.0.1])", spec);
        return -1;
    }
    snprintf(tmp, sizeof tmp, "%s", spec);
    char *at = strchr(tmp, '@');
    if (at) {
        *at = 0;
        struct in_addr ifa;
        if (inet_pton(AF_INET, at + 1, &ifa) != 1) {
            snprintf(err, errlen, "udp:%s: \"%s\" after '@' must be the IPv4 address of an interface, e.g. 127.0.0.1",
                     spec, at + 1);
            return -1;
        }
        if ((ntohl(ifa.s_addr) >> 24) != 127) {
            snprintf(err, errlen, "udp:%s: this library runs on loopback only (TTL 0, nothing leaves the host), not on "
                                  "the interface of %s; run the bench on udp:GROUP:PORT or udp:GROUP:PORT@127.0.0.1",
                     spec, at + 1);
            return -1;
        }
    }
    char *colon = strchr(tmp, ':');
    if (colon) {
        *colon = 0;
        const char *ps = colon + 1;
        unsigned long v = 0;
        bool digits = *ps != 0 && strlen(ps) <= 5;
        for (const char *c = ps; digits && *c; c++) digits = *c >= '0' && *c <= '9';
        if (digits) v = strtoul(ps, NULL, 10);
        if (!digits || v == 0 || v > 65535) {
            snprintf(err, errlen, "udp:%s: \"%s\" is not a UDP port (1 to 65535)", spec, ps);
            return -1;
        }
        *port = (unsigned)v;
    }
    if (*tmp) {
        struct in_addr g;
        if (inet_pton(AF_INET, tmp, &g) != 1) {
            snprintf(err, errlen, "udp:%s: \"%s\" is not an IPv4 address (a multicast group, e.g. 239.74.163.2)", spec,
                     tmp);
            return -1;
        }
        if ((ntohl(g.s_addr) >> 28) != 0xE) {
            snprintf(err, errlen, "udp:%s: %s is not a multicast group (224.0.0.0 to 239.255.255.255)", spec, tmp);
            return -1;
        }
        *group = g;
    }
    return 0;
}

static int open_udp(evsil_bus *b, const char *spec, char *err, size_t errlen) {
    struct in_addr g, lo;
    unsigned port = 43113;
    inet_pton(AF_INET, "239.74.163.2", &g); /* python-can's default group */
    if (spec && parse_udp_spec(spec, &g, &port, err, errlen) != 0) return -1;
    char group[INET_ADDRSTRLEN] = "";
    inet_ntop(AF_INET, &g, group, sizeof group);
    lo.s_addr = htonl(INADDR_LOOPBACK);
    b->kind = KIND_UDP;
    b->group = g.s_addr;
    b->port = (uint16_t)port;
    /* Receiver: the group's port, shared (python-can binds it too), joined on loopback. */
    b->rx_fd = socket(AF_INET, SOCK_DGRAM | SOCK_CLOEXEC, 0);
    if (b->rx_fd < 0) { set_err(err, errlen, "socket"); return -1; }
    int one = 1, zero = 0;
    setsockopt(b->rx_fd, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one);
    setsockopt(b->rx_fd, SOL_SOCKET, SO_REUSEPORT, &one, sizeof one);
#ifdef IP_MULTICAST_ALL
    setsockopt(b->rx_fd, IPPROTO_IP, IP_MULTICAST_ALL, &zero, sizeof zero);
#endif
    int rcvbuf = 1 << 20;
    setsockopt(b->rx_fd, SOL_SOCKET, SO_RCVBUF, &rcvbuf, sizeof rcvbuf);
    struct sockaddr_in a;
    memset(&a, 0, sizeof a);
    a.sin_family = AF_INET;
    a.sin_port = htons((uint16_t)port);
    a.sin_addr = g;
    if (bind(b->rx_fd, (struct sockaddr *)&a, sizeof a) < 0) { set_err(err, errlen, "bind the group port"); return -1; }
    struct ip_mreq m;
    m.imr_multiaddr = g;
    m.imr_interface = lo;
    if (setsockopt(b->rx_fd, IPPROTO_IP, IP_ADD_MEMBERSHIP, &m, sizeof m) < 0) {
        set_err(err, errlen, "join the group on loopback (inside scripts/netns-run?)");
        return -1;
    }
    /* Sender: its own ephemeral port on 127.0.0.1, TTL 0: nothing leaves the host. */
    b->tx_fd = socket(AF_INET, SOCK_DGRAM | SOCK_CLOEXEC, 0);
    if (b->tx_fd < 0) { set_err(err, errlen, "socket"); return -1; }
    unsigned char ttl = 0, loop = 1;
    setsockopt(b->tx_fd, IPPROTO_IP, IP_MULTICAST_IF, &lo, sizeof lo);
    setsockopt(b->tx_fd, IPPROTO_IP, IP_MULTICAST_TTL, &ttl, sizeof ttl);
    setsockopt(b->tx_fd, IPPROTO_IP, IP_MULTICAST_LOOP, &loop, sizeof loop);
    memset(&a, 0, sizeof a);
    a.sin_family = AF_INET;
    a.sin_addr = lo;
    if (bind(b->tx_fd, (struct sockaddr *)&a, sizeof a) < 0) { set_err(err, errlen, "bind the send socket"); return -1; }
    socklen_t al = sizeof a;
    getsockname(b->tx_fd, (struct sockaddr *)&a, &al);
    b->own_addr = a.sin_addr.s_addr;
    b->own_port = ntohs(a.sin_port);
    snprintf(b->desc, sizeof b->desc, "udp:%s:%u via 127.0.0.1", group, port);
    (void)zero;
    return 0;
}

static int open_can(evsil_bus *b, const char *iface, char *err, size_t errlen) {
#ifdef __linux__
    b->kind = KIND_CAN;
    b->rx_fd = socket(PF_CAN, SOCK_RAW | SOCK_CLOEXEC, CAN_RAW);
    if (b->rx_fd < 0) { set_err(err, errlen, "socket(PF_CAN) (is CAN in this kernel?)"); return -1; }
    struct ifreq ifr;
    memset(&ifr, 0, sizeof ifr);
    snprintf(ifr.ifr_name, sizeof ifr.ifr_name, "%s", iface);
    if (ioctl(b->rx_fd, SIOCGIFINDEX, &ifr) < 0) { set_err(err, errlen, iface); return -1; }
    struct sockaddr_can a;
    memset(&a, 0, sizeof a);
    a.can_family = AF_CAN;
    a.can_ifindex = ifr.ifr_ifindex;
    if (bind(b->rx_fd, (struct sockaddr *)&a, sizeof a) < 0) { set_err(err, errlen, "bind"); return -1; }
    b->tx_fd = b->rx_fd;
    snprintf(b->desc, sizeof b->desc, "socketcan:%s", iface);
    return 0;
#else
    (void)b; (void)iface;
    snprintf(err, errlen, "SocketCAN needs Linux");
    return -1;
#endif
}

int evsil_bus_open(evsil_bus *b, const char *url, char *err, size_t errlen) {
    memset(b, 0, sizeof *b);
    b->rx_fd = b->tx_fd = -1;
    if (!url || !*url || strcmp(url, "auto") == 0) url = "udp";
    if (strncmp(url, "udp+batch", 9) == 0) {
        /* Several frames per datagram: this library reads python-can's one frame per datagram. */
        snprintf(err, errlen, "bus %s: batched UDP is for evsil's own processes; run the bench on udp%s",
                 url, url + 9);
        return -1;
    }
    if (strcmp(url, "udp") == 0) return open_udp(b, NULL, err, errlen);
    if (strncmp(url, "udp:", 4) == 0) return open_udp(b, url + 4, err, errlen);
    if (strncmp(url, "socketcan:", 10) == 0) return open_can(b, url + 10, err, errlen);
    snprintf(err, errlen, "bus %s: use udp, udp:GROUP:PORT (optionally @127.0.0.1) or socketcan:IFACE", url);
    return -1;
}

void evsil_bus_close(evsil_bus *b) {
    if (b->tx_fd >= 0 && b->tx_fd != b->rx_fd) close(b->tx_fd);
    if (b->rx_fd >= 0) close(b->rx_fd);
    b->rx_fd = b->tx_fd = -1;
}

/* msgpack, as python-can's udp_multicast writes a message (see dbc/bus/src/udp/wire.rs). */
static size_t mp_str(uint8_t *o, const char *s) {
    size_t n = strlen(s);
    o[0] = (uint8_t)(0xA0 | n);
    memcpy(o + 1, s, n);
    return n + 1;
}

static size_t mp_uint(uint8_t *o, uint32_t v) {
    if (v < 0x80) { o[0] = (uint8_t)v; return 1; }
    if (v <= 0xFF) { o[0] = 0xCC; o[1] = (uint8_t)v; return 2; }
    if (v <= 0xFFFF) { o[0] = 0xCD; o[1] = (uint8_t)(v >> 8); o[2] = (uint8_t)v; return 3; }
    o[0] = 0xCE;
    for (int i = 0; i < 4; i++) o[1 + i] = (uint8_t)(v >> (24 - 8 * i));
    return 5;
}

/* The sender's stamp (python-can's `timestamp`): wall-clock time, but always at least 1 us after
 * the previous frame's, so the stamps tell the order sent even if the clock steps back. evsil's
 * nodes and recorder put a tick's frames back into that order when the kernel delivers them out
 * of it (docs/protocol.md): a stamp out of order would move a frame. */
static double send_stamp(evsil_bus *b) {
    struct timespec ts;
    clock_gettime(CLOCK_REALTIME, &ts);
    double t = (double)ts.tv_sec + ts.tv_nsec / 1e9;
    if (t < b->last_stamp + 1e-6) t = b->last_stamp + 1e-6;
    b->last_stamp = t;
    return t;
}

/* The longest datagram encode() writes: the 11-key map with a 5-byte ID and 8 data bytes is 165
 * bytes (the keys alone are 137). A send buffer of this size cannot overflow. */
#define DATAGRAM_MAX 192

static size_t encode(const evsil_frame *f, double t, uint8_t *o) {
    size_t p = 0;
    uint64_t bits;
    memcpy(&bits, &t, 8);
    o[p++] = 0x8B;
    p += mp_str(o + p, "timestamp");
    o[p++] = 0xCB;
    for (int i = 0; i < 8; i++) o[p++] = (uint8_t)(bits >> (56 - 8 * i));
    p += mp_str(o + p, "arbitration_id");
    p += mp_uint(o + p, f->id);
    p += mp_str(o + p, "is_extended_id");
    o[p++] = f->extended ? 0xC3 : 0xC2;
    p += mp_str(o + p, "is_remote_frame");
    o[p++] = 0xC2;
    p += mp_str(o + p, "is_error_frame");
    o[p++] = 0xC2;
    p += mp_str(o + p, "channel");
    o[p++] = 0xC0;
    p += mp_str(o + p, "dlc");
    p += mp_uint(o + p, f->len);
    p += mp_str(o + p, "data");
    o[p++] = 0xC4;
    o[p++] = f->len;
    memcpy(o + p, f->data, f->len);
    p += f->len;
    p += mp_str(o + p, "is_fd");
    o[p++] = 0xC2;
    p += mp_str(o + p, "bitrate_switch");
    o[p++] = 0xC2;
    p += mp_str(o + p, "error_state_indicator");
    o[p++] = 0xC2;
    return p;
}

typedef struct { const uint8_t *b; size_t n, p; } rd;

static int rd_u8(rd *r, uint8_t *v) { if (r->p >= r->n) return -1; *v = r->b[r->p++]; return 0; }
static int rd_be(rd *r, int k, uint64_t *v) {
    if (r->p + (size_t)k > r->n) return -1;
    *v = 0;
    for (int i = 0; i < k; i++) *v = (*v << 8) | r->b[r->p++];
    return 0;
}

/* One scalar: kind 'i' int, 'b' bool, 'n' nil, 'f' float, 's' str, 'x' bin; str/bin: ptr+len. */
typedef struct { char kind; int64_t i; double f; const uint8_t *ptr; size_t len; } mval;

static int rd_val(rd *r, mval *v) {
    uint8_t t;
    uint64_t x;
    if (rd_u8(r, &t)) return -1;
    memset(v, 0, sizeof *v);
    if (t < 0x80) { v->kind = 'i'; v->i = t; return 0; }
    if (t >= 0xE0) { v->kind = 'i'; v->i = (int8_t)t; return 0; }
    if ((t & 0xE0) == 0xA0) { v->kind = 's'; v->len = t & 0x1F; goto bytes; }
    switch (t) {
    case 0xC0: v->kind = 'n'; return 0;
    case 0xC2: case 0xC3: v->kind = 'b'; v->i = t == 0xC3; return 0;
    case 0xCC: case 0xCD: case 0xCE: case 0xCF:
        if (rd_be(r, 1 << (t - 0xCC), &x)) return -1;
        v->kind = 'i'; v->i = (int64_t)x; return 0;
    case 0xD0: case 0xD1: case 0xD2: case 0xD3: {
        int k = 1 << (t - 0xD0);
        if (rd_be(r, k, &x)) return -1;
        int sh = 64 - 8 * k;
        v->kind = 'i'; v->i = (int64_t)(x << sh) >> sh; return 0;
    }
    case 0xCA: { uint32_t u; float fl; if (rd_be(r, 4, &x)) return -1; u = (uint32_t)x; memcpy(&fl, &u, 4); v->kind = 'f'; v->f = fl; return 0; }
    case 0xCB: { double d; if (rd_be(r, 8, &x)) return -1; memcpy(&d, &x, 8); v->kind = 'f'; v->f = d; return 0; }
    case 0xD9: case 0xC4: if (rd_be(r, 1, &x)) return -1; v->kind = t == 0xC4 ? 'x' : 's'; v->len = x; goto bytes;
    case 0xDA: case 0xC5: if (rd_be(r, 2, &x)) return -1; v->kind = t == 0xC5 ? 'x' : 's'; v->len = x; goto bytes;
    default: return -1; /* arrays, maps, ext: not in a python-can message this library reads */
    }
bytes:
    if (r->p + v->len > r->n) return -1;
    v->ptr = r->b + r->p;
    r->p += v->len;
    return 0;
}

static bool key_is(const mval *k, const char *s) {
    return k->kind == 's' && k->len == strlen(s) && memcmp(k->ptr, s, k->len) == 0;
}

/* An integer, or a whole float that fits (python-can's checks pass both; as dbc/bus/src/udp/wire.rs).
 * Checked before any cast: a float out of range converted to an integer is undefined behaviour. */
static bool as_integer(const mval *v, int64_t *out) {
    if (v->kind == 'i') { *out = v->i; return true; }
    if (v->kind == 'f' && isfinite(v->f) && floor(v->f) == v->f && fabs(v->f) < 1e18) {
        *out = (int64_t)v->f;
        return true;
    }
    return false;
}

/* 1 a classic data frame, 0 something else (skipped). */
static int decode(const uint8_t *buf, size_t n, evsil_frame *f) {
    rd r = {buf, n, 0};
    uint8_t t;
    if (rd_u8(&r, &t)) return 0;
    size_t entries;
    if ((t & 0xF0) == 0x80) entries = t & 0x0F;
    else if (t == 0xDE) { uint64_t x; if (rd_be(&r, 2, &x)) return 0; entries = x; }
    else return 0;
    memset(f, 0, sizeof *f);
    f->extended = true; /* python-can's default */
    int64_t id = -1, dlc = -1; /* dlc -1: not given (nil), the data's length */
    bool have_id = false;
    for (size_t e = 0; e < entries; e++) {
        mval k, v;
        if (rd_val(&r, &k) || rd_val(&r, &v)) return 0;
        bool truth = (v.kind == 'b' || v.kind == 'i') ? v.i != 0 : (v.kind == 'f' ? v.f != 0 : false);
        if (key_is(&k, "arbitration_id")) {
            if (!as_integer(&v, &id) || id < 0) return 0;
            have_id = true;
        } else if (key_is(&k, "is_extended_id")) f->extended = truth;
        else if (key_is(&k, "is_remote_frame") || key_is(&k, "is_error_frame") || key_is(&k, "is_fd")) {
            if (truth) return 0;
        } else if (key_is(&k, "dlc")) {
            if (v.kind == 'n') dlc = -1;
            else if (!as_integer(&v, &dlc) || dlc < 0 || dlc > 8) return 0;
        } else if (key_is(&k, "data")) {
            if ((v.kind != 'x' && v.kind != 's') || v.len > 8) return 0;
            f->len = (uint8_t)v.len;
            memcpy(f->data, v.ptr, v.len);
        }
    }
    if (!have_id || r.p != n) return 0;
    if (dlc >= 0 && dlc != f->len) return 0;
    if (id > (f->extended ? 0x1FFFFFFF : 0x7FF)) return 0; /* beyond 29 bits (11 for a base frame) */
    f->id = (uint32_t)id;
    return 1;
}

static int bus_send(evsil_bus *b, const evsil_frame *f);

int evsil_bus_send(evsil_bus *b, const evsil_frame *f) {
    int r = bus_send(b, f);
    if (r == 0) b->tx_frames++;
    else b->tx_errors++;
    return r;
}

/* A frame this library can put on a classic CAN bus: 0..8 data bytes, an 11-bit ID (29-bit when
 * extended). Anything else is refused before it reaches a buffer (evsil_frame holds 8 bytes). */
static bool sendable(const evsil_frame *f) {
    return f->len <= 8 && f->id <= (f->extended ? 0x1FFFFFFFu : 0x7FFu);
}

static int bus_send(evsil_bus *b, const evsil_frame *f) {
    if (!sendable(f)) {
        errno = EINVAL;
        return -1;
    }
    if (b->kind == KIND_UDP) {
        uint8_t buf[DATAGRAM_MAX];
        size_t n = encode(f, send_stamp(b), buf);
        struct sockaddr_in a;
        memset(&a, 0, sizeof a);
        a.sin_family = AF_INET;
        a.sin_port = htons(b->port);
        a.sin_addr.s_addr = b->group;
        return sendto(b->tx_fd, buf, n, 0, (struct sockaddr *)&a, sizeof a) == (ssize_t)n ? 0 : -1;
    }
#ifdef __linux__
    struct can_frame cf;
    memset(&cf, 0, sizeof cf);
    cf.can_id = f->id | (f->extended ? CAN_EFF_FLAG : 0);
    cf.can_dlc = f->len;
    memcpy(cf.data, f->data, f->len);
    return write(b->tx_fd, &cf, sizeof cf) == (ssize_t)sizeof cf ? 0 : -1;
#else
    return -1;
#endif
}

/* Datagrams skipped (own echoes, no frame) that a receive reads through at most once its timeout has
 * passed: a burst already queued is still read when the timeout is 0, a flood cannot hold it. */
#define RECV_SKIP_BURST 256

int evsil_bus_recv(evsil_bus *b, evsil_frame *f, int timeout_ms) {
    /* It returns once timeout_ms has passed, whatever arrives: a stream of this bus's own echoes or of
     * datagrams that are no frame must not keep the caller (its peer timeout, its tick instant) waiting. */
    bool forever = timeout_ms < 0;
    int64_t deadline = mono_ns() + (int64_t)(forever ? 0 : timeout_ms) * 1000000LL;
    unsigned skipped = 0;
    int wait_ms = timeout_ms;
    for (;;) {
        struct pollfd p = {b->rx_fd, POLLIN, 0};
        int r = poll(&p, 1, wait_ms);
        if (r < 0) return errno == EINTR ? 0 : -1;
        if (r == 0) return 0;
        bool got = false;
        if (b->kind == KIND_UDP) {
            uint8_t buf[4096];
            struct sockaddr_in src;
            socklen_t sl = sizeof src;
            ssize_t n = recvfrom(b->rx_fd, buf, sizeof buf, 0, (struct sockaddr *)&src, &sl);
            if (n < 0) return errno == EINTR || errno == EAGAIN ? 0 : -1;
            if (src.sin_addr.s_addr == b->own_addr && ntohs(src.sin_port) == b->own_port) b->own_echoes++;
            else if (decode(buf, (size_t)n, f)) {
                got = true;
                b->rx_addr = src.sin_addr.s_addr;
                b->rx_port = ntohs(src.sin_port);
            } else b->rx_skipped++;
        } else {
#ifdef __linux__
            struct can_frame cf;
            ssize_t n = read(b->rx_fd, &cf, sizeof cf);
            if (n != (ssize_t)sizeof cf) return errno == EINTR ? 0 : -1;
            if (cf.can_id & (CAN_RTR_FLAG | CAN_ERR_FLAG)) {
                b->rx_skipped++;
            } else {
                f->extended = (cf.can_id & CAN_EFF_FLAG) != 0;
                f->id = cf.can_id & (f->extended ? CAN_EFF_MASK : CAN_SFF_MASK);
                f->len = cf.can_dlc > 8 ? 8 : cf.can_dlc;
                memcpy(f->data, cf.data, f->len);
                got = true;
                b->rx_addr = 0; /* SocketCAN frames carry no sender */
                b->rx_port = 0;
            }
#else
            return -1;
#endif
        }
        if (got) {
            b->rx_frames++;
            return 1;
        }
        /* Skipped: wait for the rest of the time, and no longer. */
        skipped++;
        if (forever) continue;
        int64_t left = deadline - mono_ns();
        if (left <= 0 && skipped >= RECV_SKIP_BURST) return 0;
        wait_ms = left > 0 ? (int)((left + 999999) / 1000000) : 0;
    }
}

/* ---- signals ----------------------------------------------------------------- */

uint64_t evsil_get_raw(const uint8_t *d, unsigned start, unsigned len) {
    uint64_t v = 0;
    for (unsigned i = 0; i < len; i++) {
        unsigned bit = start + i;
        v |= (uint64_t)((d[bit / 8] >> (bit % 8)) & 1u) << i;
    }
    return v;
}

int64_t evsil_get_signed(const uint8_t *d, unsigned start, unsigned len) {
    uint64_t v = evsil_get_raw(d, start, len);
    if (len < 64 && (v >> (len - 1)) & 1u) v |= ~0ull << len;
    return (int64_t)v;
}

void evsil_set_raw(uint8_t *d, unsigned start, unsigned len, uint64_t raw) {
    for (unsigned i = 0; i < len; i++) {
        unsigned bit = start + i;
        uint8_t m = (uint8_t)(1u << (bit % 8));
        if ((raw >> i) & 1u) d[bit / 8] |= m;
        else d[bit / 8] &= (uint8_t)~m;
    }
}

int64_t evsil_to_raw(double value, double factor, double offset, double min, double max) {
    if (value != value) value = 0; /* NaN */
    if (value < min) value = min;
    if (value > max) value = max;
    return (int64_t)llround((value - offset) / factor);
}

/* ---- E2E ------------------------------------------------------------------- */

uint8_t evsil_crc8(const uint8_t *data, size_t len) {
    uint8_t c = 0xFF;
    for (size_t i = 0; i < len; i++) {
        c ^= data[i];
        for (int k = 0; k < 8; k++) c = (uint8_t)(c & 0x80 ? (c << 1) ^ 0x1D : c << 1);
    }
    return (uint8_t)(c ^ 0xFF);
}

int evsil_e2e_crc(uint32_t can_id, const uint8_t *data, uint8_t len) {
    if (len > 8) return -1; /* not a classic CAN payload: refused, nothing read */
    uint8_t buf[2 + 7];
    buf[0] = (uint8_t)(can_id >> 8);
    buf[1] = (uint8_t)can_id;
    size_t n = len > 0 ? len - 1u : 0; /* at most 7 */
    if (n) memcpy(buf + 2, data + 1, n);
    return evsil_crc8(buf, 2 + n);
}

void evsil_e2e_set_counter(evsil_frame *f, uint8_t counter) {
    f->data[1] = (uint8_t)((f->data[1] & 0xF0) | (counter & 0x0F));
}

int evsil_e2e_seal(evsil_frame *f) {
    int crc = evsil_e2e_crc(f->id, f->data, f->len);
    if (crc < 0) return -1;
    f->data[0] = (uint8_t)crc;
    return 0;
}

bool evsil_e2e_ok(const evsil_frame *f) {
    return f->len >= 2 && f->len <= 8 && f->data[0] == evsil_e2e_crc(f->id, f->data, f->len);
}

/* ---- AES-128 and CMAC (FIPS 197, RFC 4493) ----------------------------------- */

static const uint8_t SBOX[256] = {
    0x63,0x7c,0x77,0x7b,0xf2,0x6b,0x6f,0xc5,0x30,0x01,0x67,0x2b,0xfe,0xd7,0xab,0x76,
    0xca,0x82,0xc9,0x7d,0xfa,0x59,0x47,0xf0,0xad,0xd4,0xa2,0xaf,0x9c,0xa4,0x72,0xc0,
    0xb7,0xfd,0x93,0x26,0x36,0x3f,0xf7,0xcc,0x34,0xa5,0xe5,0xf1,0x71,0xd8,0x31,0x15,
    0x04,0xc7,0x23,0xc3,0x18,0x96,0x05,0x9a,0x07,0x12,0x80,0xe2,0xeb,0x27,0xb2,0x75,
    0x09,0x83,0x2c,0x1a,0x1b,0x6e,0x5a,0xa0,0x52,0x3b,0xd6,0xb3,0x29,0xe3,0x2f,0x84,
    0x53,0xd1,0x00,0xed,0x20,0xfc,0xb1,0x5b,0x6a,0xcb,0xbe,0x39,0x4a,0x4c,0x58,0xcf,
    0xd0,0xef,0xaa,0xfb,0x43,0x4d,0x33,0x85,0x45,0xf9,0x02,0x7f,0x50,0x3c,0x9f,0xa8,
    0x51,0xa3,0x40,0x8f,0x92,0x9d,0x38,0xf5,0xbc,0xb6,0xda,0x21,0x10,0xff,0xf3,0xd2,
    0xcd,0x0c,0x13,0xec,0x5f,0x97,0x44,0x17,0xc4,0xa7,0x7e,0x3d,0x64,0x5d,0x19,0x73,
    0x60,0x81,0x4f,0xdc,0x22,0x2a,0x90,0x88,0x46,0xee,0xb8,0x14,0xde,0x5e,0x0b,0xdb,
    0xe0,0x32,0x3a,0x0a,0x49,0x06,0x24,0x5c,0xc2,0xd3,0xac,0x62,0x91,0x95,0xe4,0x79,
    0xe7,0xc8,0x37,0x6d,0x8d,0xd5,0x4e,0xa9,0x6c,0x56,0xf4,0xea,0x65,0x7a,0xae,0x08,
    0xba,0x78,0x25,0x2e,0x1c,0xa6,0xb4,0xc6,0xe8,0xdd,0x74,0x1f,0x4b,0xbd,0x8b,0x8a,
    0x70,0x3e,0xb5,0x66,0x48,0x03,0xf6,0x0e,0x61,0x35,0x57,0xb9,0x86,0xc1,0x1d,0x9e,
    0xe1,0xf8,0x98,0x11,0x69,0xd9,0x8e,0x94,0x9b,0x1e,0x87,0xe9,0xce,0x55,0x28,0xdf,
    0x8c,0xa1,0x89,0x0d,0xbf,0xe6,0x42,0x68,0x41,0x99,0x2d,0x0f,0xb0,0x54,0xbb,0x16};

static uint8_t xtime(uint8_t x) { return (uint8_t)((x << 1) ^ ((x & 0x80) ? 0x1B : 0)); }

void evsil_aes128_encrypt(const uint8_t key[16], const uint8_t in[16], uint8_t out[16]) {
    uint8_t rk[176], s[16], rcon = 1;
    memcpy(rk, key, 16);
    for (int i = 16; i < 176; i += 4) {
        uint8_t t[4] = {rk[i - 4], rk[i - 3], rk[i - 2], rk[i - 1]};
        if (i % 16 == 0) {
            uint8_t u = t[0];
            t[0] = (uint8_t)(SBOX[t[1]] ^ rcon);
            t[1] = SBOX[t[2]];
            t[2] = SBOX[t[3]];
            t[3] = SBOX[u];
            rcon = xtime(rcon);
        }
        for (int k = 0; k < 4; k++) rk[i + k] = (uint8_t)(rk[i - 16 + k] ^ t[k]);
    }
    for (int i = 0; i < 16; i++) s[i] = (uint8_t)(in[i] ^ rk[i]);
    for (int round = 1; round <= 10; round++) {
        uint8_t t[16];
        /* SubBytes + ShiftRows (state is column-major: s[4*c + r]) */
        for (int c = 0; c < 4; c++)
            for (int r = 0; r < 4; r++) t[4 * c + r] = SBOX[s[4 * ((c + r) % 4) + r]];
        if (round < 10) {
            for (int c = 0; c < 4; c++) {
                uint8_t *a = t + 4 * c, a0 = a[0], a1 = a[1], a2 = a[2], a3 = a[3];
                uint8_t all = (uint8_t)(a0 ^ a1 ^ a2 ^ a3);
                a[0] = (uint8_t)(a0 ^ all ^ xtime((uint8_t)(a0 ^ a1)));
                a[1] = (uint8_t)(a1 ^ all ^ xtime((uint8_t)(a1 ^ a2)));
                a[2] = (uint8_t)(a2 ^ all ^ xtime((uint8_t)(a2 ^ a3)));
                a[3] = (uint8_t)(a3 ^ all ^ xtime((uint8_t)(a3 ^ a0)));
            }
        }
        for (int i = 0; i < 16; i++) s[i] = (uint8_t)(t[i] ^ rk[16 * round + i]);
    }
    memcpy(out, s, 16);
}

static void dbl(uint8_t b[16]) {
    uint8_t carry = (uint8_t)(b[0] >> 7);
    for (int i = 0; i < 15; i++) b[i] = (uint8_t)((b[i] << 1) | (b[i + 1] >> 7));
    b[15] = (uint8_t)((b[15] << 1) ^ (carry ? 0x87 : 0));
}

void evsil_aes_cmac(const uint8_t key[16], const uint8_t *msg, size_t len, uint8_t mac[16]) {
    uint8_t k1[16] = {0}, k2[16], x[16] = {0}, last[16];
    evsil_aes128_encrypt(key, k1, k1);
    dbl(k1);
    memcpy(k2, k1, 16);
    dbl(k2);
    size_t blocks = len == 0 ? 1 : (len + 15) / 16;
    bool complete = len != 0 && len % 16 == 0;
    for (size_t b = 0; b + 1 < blocks; b++) {
        for (int i = 0; i < 16; i++) x[i] ^= msg[16 * b + i];
        evsil_aes128_encrypt(key, x, x);
    }
    size_t off = 16 * (blocks - 1), rest = len - off;
    for (size_t i = 0; i < 16; i++) {
        uint8_t m = i < rest ? msg[off + i] : (i == rest ? 0x80 : 0);
        last[i] = (uint8_t)(m ^ (complete ? k1[i] : k2[i]));
    }
    for (int i = 0; i < 16; i++) x[i] ^= last[i];
    evsil_aes128_encrypt(key, x, mac);
}

void evsil_secoc_default_key(uint32_t can_id, uint8_t key[16]) {
    memcpy(key, "EVSIL-TEST-KEY", 14);
    key[14] = (uint8_t)(can_id >> 8);
    key[15] = (uint8_t)can_id;
}

void evsil_secoc_mac(const uint8_t key[16], uint16_t data_id, const uint8_t *payload, size_t n,
                     uint64_t fv, uint8_t mac3[3]) {
    uint8_t buf[2 + 8 + 8], mac[16];
    buf[0] = (uint8_t)(data_id >> 8);
    buf[1] = (uint8_t)data_id;
    memcpy(buf + 2, payload, n);
    for (int i = 0; i < 8; i++) buf[2 + n + (size_t)i] = (uint8_t)(fv >> (56 - 8 * i));
    evsil_aes_cmac(key, buf, 2 + n + 8, mac);
    memcpy(mac3, mac, 3);
}

/* ---- the SecOC key file (docs/secoc.md) ----------------------------------------------
 * Read as dbc/src/secoc/keys.rs (and evsil_harness.secoc) read it, so a file the nodes refuse is
 * refused here too: at most 64 kB of UTF-8 text, lines split at \n, each trimmed of Unicode white
 * space; blank lines and lines starting with # are ignored; every other line is `MESSAGE = KEY`
 * with exactly 32 hex digits (nothing else after them), one line per message, each message once.
 * The messages say what is wrong, name the file and the line, and never quote a key. */

#define KEY_FILE_MAX (64 * 1024)
#define KEY_SYNTAX "(expected `MESSAGE = 32 hex digits`, one line per message; see docs/secoc.md)"

static const char *const KEY_NAMES[3] = {"VCU_MotorCmd", "VCU_BrakeCmd", "VCU_Status"};
#define KEY_KNOWN "VCU_MotorCmd, VCU_BrakeCmd, VCU_Status"

/* Length of the UTF-8 sequence at p (n bytes left) if it is one, else 0. */
static size_t utf8_len(const unsigned char *p, size_t n) {
    unsigned c = p[0];
    size_t k = c < 0x80 ? 1 : (c & 0xE0) == 0xC0 ? 2 : (c & 0xF0) == 0xE0 ? 3 : (c & 0xF8) == 0xF0 ? 4 : 0;
    if (!k || k > n) return 0;
    uint32_t cp = k == 1 ? c : c & (0x7Fu >> k);
    for (size_t i = 1; i < k; i++) {
        if ((p[i] & 0xC0) != 0x80) return 0;
        cp = (cp << 6) | (p[i] & 0x3Fu);
    }
    static const uint32_t min[5] = {0, 0, 0x80, 0x800, 0x10000};
    if (cp < min[k] || cp > 0x10FFFF || (cp >= 0xD800 && cp <= 0xDFFF)) return 0; /* overlong, surrogate */
    return k;
}

static bool utf8_valid(const unsigned char *p, size_t n) {
    for (size_t i = 0; i < n;) {
        size_t k = utf8_len(p + i, n - i);
        if (!k) return false;
        i += k;
    }
    return true;
}

/* Bytes of the Unicode White_Space character at p (n bytes left; what Rust's str::trim strips), else 0. */
static size_t white_at(const unsigned char *p, size_t n) {
    if (n >= 1 && (p[0] == ' ' || (p[0] >= 0x09 && p[0] <= 0x0D))) return 1;
    if (n >= 2 && p[0] == 0xC2 && (p[1] == 0x85 || p[1] == 0xA0)) return 2;          /* NEL, NBSP */
    if (n >= 3) {
        if (p[0] == 0xE1 && p[1] == 0x9A && p[2] == 0x80) return 3;                      /* U+1680 */
        if (p[0] == 0xE2 && p[1] == 0x80 && ((p[2] >= 0x80 && p[2] <= 0x8A) || p[2] == 0xA8 || p[2] == 0xA9 ||
                                             p[2] == 0xAF))
            return 3;                                                  /* U+2000..200A, 2028, 2029, 202F */
        if (p[0] == 0xE2 && p[1] == 0x81 && p[2] == 0x9F) return 3;                      /* U+205F */
        if (p[0] == 0xE3 && p[1] == 0x80 && p[2] == 0x80) return 3;                      /* U+3000 */
    }
    return 0;
}

/* [*b, *e) without white space at both ends (valid UTF-8: a suffix that matches is a whole character). */
static void trim_white(const unsigned char **b, const unsigned char **e) {
    size_t k;
    while (*b < *e && (k = white_at(*b, (size_t)(*e - *b))) != 0) *b += k;
    for (;;) {
        size_t n = (size_t)(*e - *b), got = 0;
        for (k = 1; k <= 3 && k <= n && !got; k++)
            if (white_at(*e - k, k) == k) got = k;
        if (!got) break;
        *e -= got;
    }
}

static int hexval(unsigned char c) {
    return c >= '0' && c <= '9' ? c - '0' : c >= 'a' && c <= 'f' ? c - 'a' + 10 : c >= 'A' && c <= 'F' ? c - 'A' + 10 : -1;
}

/* Text that may appear in a message: shaped like a DBC name, without a run of 8 hex digits (a key?). */
static bool shows_as_a_name(const unsigned char *b, size_t n) {
    if (n == 0 || n > 64 || !((b[0] >= 'A' && b[0] <= 'Z') || (b[0] >= 'a' && b[0] <= 'z') || b[0] == '_'))
        return false;
    int run = 0;
    for (size_t i = 0; i < n; i++) {
        unsigned char c = b[i];
        bool alnum = (c >= '0' && c <= '9') || (c >= 'A' && c <= 'Z') || (c >= 'a' && c <= 'z');
        if (!alnum && c != '_') return false;
        run = hexval(c) >= 0 ? run + 1 : 0;
        if (run >= 8) return false;
    }
    return true;
}

static int key_error(char *err, size_t errlen, const char *path, int line, const char *fmt, ...)
    __attribute__((format(printf, 5, 6)));
static int key_error(char *err, size_t errlen, const char *path, int line, const char *fmt, ...) {
    char why[200];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(why, sizeof why, fmt, ap);
    va_end(ap);
    if (err && errlen) snprintf(err, errlen, "SecOC key file %s, line %d: %s " KEY_SYNTAX, path, line, why);
    return -1;
}

/* Parses a key file's text into keys (by KEY_NAMES' order): 0, or -1 with the reason in err. */
static int parse_keys(const unsigned char *text, size_t len, const char *path, uint8_t keys[3][16], char *err,
                      size_t errlen) {
    bool seen[3] = {false, false, false};
    const unsigned char *p = text, *end = text + len;
    for (int lineno = 1; p < end; lineno++) {
        const unsigned char *nl = memchr(p, '\n', (size_t)(end - p));
        const unsigned char *b = p, *e = nl ? nl : end;
        p = nl ? nl + 1 : end;
        trim_white(&b, &e);
        if (b == e || *b == '#') continue;
        const unsigned char *eq = memchr(b, '=', (size_t)(e - b));
        if (!eq) return key_error(err, errlen, path, lineno, "no `=`");
        const unsigned char *nb = b, *ne = eq, *hb = eq + 1, *he = e;
        trim_white(&nb, &ne);
        trim_white(&hb, &he);
        size_t nn = (size_t)(ne - nb), hn = (size_t)(he - hb);
        int which = -1;
        for (int k = 0; k < 3; k++)
            if (nn == strlen(KEY_NAMES[k]) && memcmp(nb, KEY_NAMES[k], nn) == 0) which = k;
        if (which < 0) {
            if (shows_as_a_name(nb, nn))
                return key_error(err, errlen, path, lineno, "`%.*s` is not a protected message (known: " KEY_KNOWN ")",
                                 (int)nn, (const char *)nb);
            return key_error(err, errlen, path, lineno,
                             "the text before `=` is not a message name (not shown: it may hold key material; is "
                             "the line the wrong way round?) (known: " KEY_KNOWN ")");
        }
        const char *name = KEY_NAMES[which];
        if (seen[which]) return key_error(err, errlen, path, lineno, "a second key for %s", name);
        for (size_t i = 0; i < hn; i++)
            if (hexval(hb[i]) < 0)
                return key_error(err, errlen, path, lineno, "the key of %s is not hex (only 0-9, a-f, A-F)", name);
        if (hn != 32)
            return key_error(err, errlen, path, lineno,
                             "the key of %s has %zu hex digits, an AES-128 key needs 32 (16 bytes)", name, hn);
        for (int i = 0; i < 16; i++) keys[which][i] = (uint8_t)(hexval(hb[2 * i]) << 4 | hexval(hb[2 * i + 1]));
        seen[which] = true;
    }
    for (int k = 0; k < 3; k++)
        if (!seen[k]) {
            if (err && errlen)
                snprintf(err, errlen, "SecOC key file %s: no key for %s (every protected message needs one: " KEY_KNOWN ")",
                         path, KEY_NAMES[k]);
            return -1;
        }
    return 0;
}

/* Reads the key file at path into s's keys (left unchanged on an error). */
static int load_keys(evsil_secoc *s, const char *path, char *err, size_t errlen) {
    FILE *f = fopen(path, "rb");
    if (!f) {
        snprintf(err, errlen, "SecOC key file %s: cannot read it (%s); give a readable file with --secoc-keys FILE "
                              "or [secoc] keys = \"FILE\" (format: docs/secoc.md)", path, strerror(errno));
        return -1;
    }
    unsigned char *text = malloc(KEY_FILE_MAX + 1);
    if (!text) {
        fclose(f);
        snprintf(err, errlen, "SecOC key file %s: out of memory", path);
        return -1;
    }
    size_t n = fread(text, 1, KEY_FILE_MAX + 1, f);
    int bad = ferror(f);
    int saved = errno;
    fclose(f);
    int rc = -1;
    uint8_t keys[3][16];
    if (bad)
        snprintf(err, errlen, "SecOC key file %s: cannot read it (%s); give a readable file with --secoc-keys FILE "
                              "or [secoc] keys = \"FILE\" (format: docs/secoc.md)", path, strerror(saved));
    else if (n > KEY_FILE_MAX)
        snprintf(err, errlen, "SecOC key file %s: larger than %d bytes, not a key file (format: docs/secoc.md)", path,
                 KEY_FILE_MAX);
    else if (!utf8_valid(text, n))
        key_error(err, errlen, path, 0, "not UTF-8 text");
    else if ((rc = parse_keys(text, n, path, keys, err, errlen)) == 0) {
        memcpy(s->key_motor, keys[0], 16);
        memcpy(s->key_brake, keys[1], 16);
        memcpy(s->key_status, keys[2], 16);
    }
    memset(keys, 0, sizeof keys); /* no copies of the keys left behind */
    memset(text, 0, n);
    free(text);
    return rc;
}

int evsil_secoc_init(evsil_secoc *s, char *err, size_t errlen) {
    memset(s, 0, sizeof *s);
    const char *env = getenv("EVSIL_SECOC");
    s->enabled = env ? strcmp(env, "0") != 0 : EVSIL_SECOC_DEFAULT != 0;
    evsil_secoc_default_key(EVSIL_ID_VCU_MOTOR_CMD, s->key_motor);
    evsil_secoc_default_key(EVSIL_ID_VCU_BRAKE_CMD, s->key_brake);
    evsil_secoc_default_key(EVSIL_ID_VCU_STATUS, s->key_status);
    const char *keys = getenv("EVSIL_SECOC_KEYS");
    if (keys && *keys) return load_keys(s, keys, err, errlen);
    return 0;
}

/* Freshness + MAC into bytes 4..7 of `dst`, authenticating `auth` bytes 1..n. */
static void secoc_put(const uint8_t key[16], uint16_t data_id, const uint8_t *auth_bytes, size_t n,
                      uint64_t *fv, uint8_t *dst) {
    *fv += 1;
    uint8_t mac[3];
    evsil_secoc_mac(key, data_id, auth_bytes, n, *fv, mac);
    dst[4] = (uint8_t)(*fv & 0xFF);
    dst[5] = mac[0];
    dst[6] = mac[1];
    dst[7] = mac[2];
}

/* ---- the VCU's frames ----------------------------------------------------------- */

int evsil_vcu_tx_init(evsil_vcu_tx *t, char *err, size_t errlen) {
    memset(t, 0, sizeof *t);
    return evsil_secoc_init(&t->secoc, err, errlen);
}

static uint8_t next_counter(uint8_t *c) {
    uint8_t v = *c;
    *c = (uint8_t)((v + 1) % 15);
    return v;
}

int evsil_vcu_frames(evsil_vcu_tx *t, int mode, double torque_nm, double hyd_brake_nm, int state,
                     double throttle_pct, double brake_pct, double target_kmh, evsil_frame *out) {
    evsil_secoc *s = &t->secoc;
    int n = 0;
    /* VCU_MotorCmd: MotorMode 12|2, MotorTorqueReq 16|16 signed 0.1 Nm. */
    evsil_frame *m = &out[n++];
    memset(m, 0, sizeof *m);
    m->id = EVSIL_ID_VCU_MOTOR_CMD;
    m->len = 8;
    evsil_e2e_set_counter(m, next_counter(&t->motor));
    evsil_set_raw(m->data, 12, 2, (uint64_t)(mode & 3));
    evsil_set_raw(m->data, 16, 16, (uint64_t)evsil_to_raw(torque_nm, 0.1, 0, -500, 500));
    if (s->enabled) secoc_put(s->key_motor, EVSIL_ID_VCU_MOTOR_CMD, m->data + 1, 3, &s->fv_motor, m->data);
    evsil_e2e_seal(m);
    /* VCU_BrakeCmd: HydBrakeTorqueReq 16|16 0.5 Nm; 8 bytes with SecOC, 4 without. */
    evsil_frame *b = &out[n++];
    memset(b, 0, sizeof *b);
    b->id = EVSIL_ID_VCU_BRAKE_CMD;
    b->len = s->enabled ? 8 : 4;
    evsil_e2e_set_counter(b, next_counter(&t->brake));
    evsil_set_raw(b->data, 16, 16, (uint64_t)evsil_to_raw(hyd_brake_nm, 0.5, 0, 0, 20000));
    if (s->enabled) secoc_put(s->key_brake, EVSIL_ID_VCU_BRAKE_CMD, b->data + 1, 3, &s->fv_brake, b->data);
    evsil_e2e_seal(b);
    /* VCU_Status: VcuState 12|3, ThrottlePedal 16|10 0.1 %, BrakePedal 26|10, TargetSpeed 36|15 0.01 km/h. */
    evsil_frame *st = &out[n++];
    memset(st, 0, sizeof *st);
    st->id = EVSIL_ID_VCU_STATUS;
    st->len = 8;
    evsil_e2e_set_counter(st, next_counter(&t->status));
    evsil_set_raw(st->data, 12, 3, (uint64_t)(state & 7));
    evsil_set_raw(st->data, 16, 10, (uint64_t)evsil_to_raw(throttle_pct, 0.1, 0, 0, 100));
    evsil_set_raw(st->data, 26, 10, (uint64_t)evsil_to_raw(brake_pct, 0.1, 0, 0, 100));
    evsil_set_raw(st->data, 36, 15, (uint64_t)evsil_to_raw(target_kmh, 0.01, 0, 0, 300));
    evsil_e2e_seal(st);
    if (s->enabled) {
        /* VCU_StatusAuth authenticates the VCU_Status just built (its bytes 1..7). */
        evsil_frame *a = &out[n++];
        memset(a, 0, sizeof *a);
        a->id = EVSIL_ID_VCU_STATUS_AUTH;
        a->len = 8;
        evsil_e2e_set_counter(a, next_counter(&s->auth_counter));
        secoc_put(s->key_status, EVSIL_ID_VCU_STATUS, st->data + 1, 7, &s->fv_status, a->data);
        evsil_e2e_seal(a);
    }
    return n;
}

/* ---- running a node ---------------------------------------------------------------- */

static volatile sig_atomic_t stop_signal = 0;
static void on_signal(int sig) { stop_signal = sig; }

static void install_signals(void) {
    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal;
    sigaction(SIGTERM, &sa, NULL);
    sigaction(SIGINT, &sa, NULL);
}

static double mono_s(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + ts.tv_nsec / 1e9;
}

static int64_t mono_ns(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (int64_t)ts.tv_sec * 1000000000LL + ts.tv_nsec;
}

void evsil_run_opts_default(evsil_run_opts *o) {
    memset(o, 0, sizeof *o);
    const char *s = getenv("EVSIL_SESSION");
    o->session = s ? (uint16_t)strtoul(s, NULL, 16) : 0;
    o->peer_timeout_s = 10.0;
    o->start_timeout_s = 30.0;
    const char *r = getenv("EVSIL_REPORT");
    o->report_path = r && *r ? r : NULL;
}

/* ---- dying with the launcher ------------------------------------------------------------ */

/* The parent of `pid` from /proc (Linux), or -1. */
static long parent_of(long pid) {
    char path[64], buf[512];
    snprintf(path, sizeof path, "/proc/%ld/stat", pid);
    FILE *f = fopen(path, "r");
    if (!f) return -1;
    size_t n = fread(buf, 1, sizeof buf - 1, f);
    fclose(f);
    buf[n] = 0;
    const char *close = strrchr(buf, ')'); /* "pid (comm) state ppid ...": comm may hold ')' and spaces */
    char state;
    long ppid;
    if (!close || sscanf(close + 1, " %c %ld", &state, &ppid) != 2) return -1;
    return ppid;
}

/* True when `ancestor` is `pid` or one of its ancestors. */
static bool descends_from(long pid, long ancestor) {
    for (int depth = 0; depth < 64 && pid > 1; depth++) {
        if (pid == ancestor) return true;
        pid = parent_of(pid);
    }
    return false;
}

int evsil_die_with_launcher(char *err, size_t errlen) {
    const char *raw = getenv("EVSIL_LAUNCHER_PID");
    if (!raw || !*raw) return 0; /* started by hand: left alone */
    char *end;
    errno = 0;
    long launcher = strtol(raw, &end, 10);
    while (*end == ' ' || *end == '\t' || *end == '\n') end++;
    if (errno || end == raw || *end || launcher <= 1) {
        fprintf(stderr, "evsil: EVSIL_LAUNCHER_PID=%s is not a process id: not tied to a launcher\n", raw);
        return 0;
    }
#ifdef __linux__
    /* The kernel sends SIGTERM when the parent goes, even when evsil run is SIGKILLed: the run functions
     * stop on it as on any SIGTERM and write the report. */
    if (prctl(PR_SET_PDEATHSIG, SIGTERM, 0, 0, 0) != 0)
        fprintf(stderr, "evsil: cannot ask to die with the launcher (PR_SET_PDEATHSIG): %s\n", strerror(errno));
#endif
    /* Checked after the request: a launcher that dies from here on sends the signal. */
    long parent = (long)getppid();
    if (parent == launcher) return 0;
    if (descends_from(parent, launcher)) {
        /* A wrapper in between (a script, sh -c without exec): the signal comes when it goes, not evsil run. */
        fprintf(stderr, "evsil: started by evsil run (pid %ld) through pid %ld, not by it directly: this program "
                        "dies with pid %ld, not with evsil run; start it with exec (sh -c 'exec my-vcu' sh)\n",
                launcher, parent, parent);
        return 0;
    }
    snprintf(err, errlen, "the launcher (pid %ld) is gone (parent now pid %ld): stopping", launcher, parent);
    return -1;
}

/* The value of `--name VALUE` or `--name=VALUE` in argv (the last one given), else NULL. */
static const char *arg_value(int argc, char **argv, const char *name) {
    size_t n = strlen(name);
    const char *v = NULL;
    for (int i = 1; i < argc; i++) {
        if (strcmp(argv[i], name) == 0 && i + 1 < argc) v = argv[++i];
        else if (strncmp(argv[i], name, n) == 0 && argv[i][n] == '=') v = argv[i] + n + 1;
    }
    return v;
}

void evsil_run_opts_args(evsil_run_opts *o, int argc, char **argv) {
    const char *s = arg_value(argc, argv, "--session");
    if (s) o->session = (uint16_t)strtoul(s, NULL, 16);
    const char *r = arg_value(argc, argv, "--report");
    if (r && *r) o->report_path = r;
}

/* ---- the node report -------------------------------------------------------------- */

static void json_str(FILE *f, const char *s) {
    fputc('"', f);
    for (; s && *s; s++) {
        unsigned char c = (unsigned char)*s;
        if (c == '"' || c == '\\') fprintf(f, "\\%c", c);
        else if (c < 0x20) fprintf(f, "\\u%04x", c);
        else fputc(c, f);
    }
    fputc('"', f);
}

static void json_percentiles(FILE *f, const evsil_percentiles *p) {
    if (p->count == 0) { fputs("null", f); return; }
    fprintf(f, "{ \"p50\": %.3f, \"p99\": %.3f, \"max\": %.3f, \"count\": %llu }", p->p50, p->p99, p->max,
            (unsigned long long)p->count);
}

/* Peak resident set size, kB (VmHWM), 0 if unknown. */
static unsigned long long peak_rss_kb(void) {
    FILE *f = fopen("/proc/self/status", "r");
    if (!f) return 0;
    char line[256];
    unsigned long long kb = 0;
    while (fgets(line, sizeof line, f))
        if (strncmp(line, "VmHWM:", 6) == 0) { kb = strtoull(line + 6, NULL, 10); break; }
    fclose(f);
    return kb;
}

int evsil_write_report(const char *path, const char *mode, const evsil_bus *bus, const evsil_run_stats *s) {
    FILE *f = fopen(path, "w");
    if (!f) return -1;
#define U(x) ((unsigned long long)(x))
    fputs("{\n  \"node\": \"vcu\",\n  \"client\": \"evsil C client (clients/c)\",\n  \"mode\": ", f);
    json_str(f, mode);
    fputs(",\n  \"bus\": ", f);
    json_str(f, bus ? bus->desc : "");
    fprintf(f, ",\n  \"ticks\": %llu,\n  \"sim_time_s\": %.2f,\n", U(s->ticks), s->sim_time_s);
    fprintf(f, "  \"frames_sent\": %llu,\n  \"frames_received\": %llu,\n  \"send_errors\": %llu,\n",
            U(s->frames_sent), U(s->frames_received), U(s->send_errors));
    fprintf(f, "  \"deadline_misses\": %llu,\n  \"lockstep_missing_frames\": %llu,\n  \"foreign_frames\": %llu,\n",
            U(s->deadline_misses), U(s->lockstep_missing_frames), U(s->foreign_frames));
    fprintf(f, "  \"stray_markers\": %llu,\n  \"peer_reordered\": 0,\n  \"e2e_rejected\": %llu,\n",
            U(s->stray_markers), U(s->e2e_rejected));
    fputs("  \"tick_lateness_us\": ", f);
    json_percentiles(f, &s->tick_lateness_us);
    fputs(",\n  \"tick_work_us\": ", f);
    json_percentiles(f, &s->tick_work_us);
    fprintf(f, ",\n  \"rt\": null,\n  \"counters\": { \"e2e_rejected\": %llu, \"hello_sent\": %llu, \"overruns\": %llu, "
               "\"rx_ignored\": %llu, \"rx_overflow\": %llu, \"stale_frames\": %llu },\n",
            U(s->e2e_rejected), U(s->hello_sent), U(s->overruns), U(s->rx_ignored), U(s->rx_overflow),
            U(s->stale_frames));
    if (bus)
        fprintf(f, "  \"bus_stats\": { \"malformed\": %llu, \"own_echoes\": %llu, \"received\": %llu, \"send_errors\": %llu, "
                   "\"sent\": %llu },\n",
                U(bus->rx_skipped), U(bus->own_echoes), U(bus->rx_frames), U(bus->tx_errors), U(bus->tx_frames));
    else
        fputs("  \"bus_stats\": {},\n", f);
    fprintf(f, "  \"peak_rss_kb\": %llu,\n  \"exit_reason\": ", peak_rss_kb());
    json_str(f, s->exit_reason);
    fputs("\n}\n", f);
#undef U
    return fclose(f) == 0 ? 0 : -1;
}

/* Durations in us, 1 us bins up to 20 ms (later ones in the last bin; the maximum is exact). */
#define HIST_BINS 20000
typedef struct { uint32_t *bins; uint64_t count; double max; } us_hist;

static void hist_add(us_hist *h, double us) {
    if (us < 0) us = 0;
    if (us > h->max) h->max = us;
    h->count++;
    if (h->bins) h->bins[us >= HIST_BINS - 1 ? HIST_BINS - 1 : (size_t)us]++;
}

static double hist_q(const us_hist *h, double q) {
    uint64_t want = (uint64_t)ceil(q * (double)h->count), acc = 0;
    if (want < 1) want = 1;
    for (size_t i = 0; h->bins && i < HIST_BINS - 1; i++) {
        acc += h->bins[i];
        if (acc >= want) return (double)i < h->max ? (double)i : h->max;
    }
    return h->max;
}

static void hist_into(const us_hist *h, evsil_percentiles *p) {
    memset(p, 0, sizeof *p);
    if (!h->count || !h->bins) return;
    p->p50 = hist_q(h, 0.50);
    p->p99 = hist_q(h, 0.99);
    p->max = h->max;
    p->count = h->count;
}

static void set_reason(evsil_run_stats *st, const char *fmt, ...) __attribute__((format(printf, 2, 3)));
static void set_reason(evsil_run_stats *st, const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(st->exit_reason, sizeof st->exit_reason, fmt, ap);
    va_end(ap);
}

/* The end of a run: the counts from the bus, one line on stderr, the report if asked for. */
static void finish_run(const evsil_bus *bus, const evsil_run_opts *o, evsil_run_stats *st, const char *mode,
                       const us_hist *work, const us_hist *late) {
    st->frames_sent = bus->tx_frames;
    st->send_errors = bus->tx_errors;
    st->frames_received = bus->rx_frames;
    hist_into(work, &st->tick_work_us);
    hist_into(late, &st->tick_lateness_us);
    fprintf(stderr, "evsil: %llu ticks (%.2f s), %llu frames sent (%llu of them start-up announcements), %llu received, "
                    "%llu deadline misses, %llu overruns (%s)\n",
            (unsigned long long)st->ticks, st->sim_time_s, (unsigned long long)st->frames_sent,
            (unsigned long long)st->hello_sent, (unsigned long long)st->frames_received,
            (unsigned long long)st->deadline_misses, (unsigned long long)st->overruns, st->exit_reason);
    if (st->foreign_frames || st->stale_frames || st->rx_overflow)
        fprintf(stderr, "evsil: dropped %llu foreign frames (another sender's, or of another session), %llu stale "
                        "plant frames (beyond a tick's TickFrames) and %llu for want of room\n",
                (unsigned long long)st->foreign_frames, (unsigned long long)st->stale_frames,
                (unsigned long long)st->rx_overflow);
    if (o->report_path && *o->report_path && evsil_write_report(o->report_path, mode, bus, st) != 0)
        fprintf(stderr, "evsil: cannot write the report %s: %s\n", o->report_path, strerror(errno));
}

/* The plant's side of the DBC (MCU, BMS, ESC and its SIL_ frames). */
static bool from_plant(uint32_t id) {
    switch (id) {
    case 0x120: case 0x130: case 0x140: case 0x710: case 0x711: case 0x720: case 0x721: return true;
    default: return false;
    }
}

typedef struct { bool ok; uint32_t index; uint8_t frames; bool end; uint16_t session; } tick_marker;

static tick_marker decode_tick(const evsil_frame *f) {
    tick_marker m = {0};
    if (f->id != EVSIL_ID_SIL_TICK || f->extended || f->len != 8) return m;
    m.ok = true;
    m.index = (uint32_t)evsil_get_raw(f->data, 0, 32);
    m.frames = (uint8_t)evsil_get_raw(f->data, 32, 8);
    m.end = evsil_get_raw(f->data, 41, 1) != 0;
    m.session = (uint16_t)evsil_get_raw(f->data, 48, 16);
    return m;
}

/* A protocol frame (SIL_Tick, SIL_TickAck, SIL_RecorderAck) of another session, or one that does not decode. */
static bool foreign_protocol(const evsil_frame *f, uint16_t session) {
    unsigned need = f->id == 0x702 ? 6 : 8, at = f->id == 0x702 ? 32 : 48;
    if (f->id < 0x700 || f->id > 0x702) return false;
    if (f->extended || f->len != need) return true;
    return (uint16_t)evsil_get_raw(f->data, at, 16) != session;
}

static evsil_frame ack_frame(uint16_t session, uint32_t index, int frames) {
    evsil_frame f;
    memset(&f, 0, sizeof f);
    f.id = EVSIL_ID_SIL_TICK_ACK;
    f.len = 8;
    evsil_set_raw(f.data, 0, 32, index);
    evsil_set_raw(f.data, 32, 8, (uint64_t)frames);
    evsil_set_raw(f.data, 48, 16, session);
    return f;
}

/* Sends one frame of the run. The first one refused is named on stderr with why; all are counted
 * (the report's send_errors) and the run goes on, as the Python client does. */
static int send_run_frame(evsil_bus *bus, const evsil_frame *f, bool *warned) {
    int r = evsil_bus_send(bus, f);
    if (r != 0 && !*warned) {
        *warned = true;
        if (f->len > 8)
            fprintf(stderr, "evsil: cannot send 0x%03X: len %u, but a classic CAN frame carries 0..8 bytes "
                            "(fix the frame your tick function builds; counted in send_errors)\n",
                    (unsigned)f->id, (unsigned)f->len);
        else if (!sendable(f))
            fprintf(stderr, "evsil: cannot send 0x%X: the ID needs %s (counted in send_errors)\n", (unsigned)f->id,
                    f->extended ? "29 bits at most" : "11 bits, or set extended");
        else
            fprintf(stderr, "evsil: cannot send 0x%03X on %s: %s (counted in send_errors)\n", (unsigned)f->id,
                    bus->desc, strerror(errno));
    }
    return r;
}

#define MAX_PENDING 256
#define MAX_OUT 32
#define TICK_NS 10000000LL

/* Keeps `f` (sent by `from`, where the bus names senders) among the pending frames; when they are full the
 * oldest goes (counted): the newest are the ones a tick takes. `from_` may be NULL (not kept). */
static void keep(evsil_frame *pending, uint64_t *from_, int *n, const evsil_frame *f, uint64_t from,
                 evsil_run_stats *st) {
    if (*n == MAX_PENDING) {
        st->rx_overflow++;
        memmove(pending, pending + 1, sizeof(evsil_frame) * (MAX_PENDING - 1));
        if (from_) memmove(from_, from_ + 1, sizeof(uint64_t) * (MAX_PENDING - 1));
        *n = MAX_PENDING - 1;
    }
    if (from_) from_[*n] = from;
    pending[(*n)++] = *f;
}

/* Drops the `k` oldest pending frames. */
static void drop_oldest(evsil_frame *pending, uint64_t *from_, int *n, int k) {
    if (k <= 0) return;
    if (k > *n) k = *n;
    memmove(pending, pending + k, sizeof(evsil_frame) * (size_t)(*n - k));
    if (from_) memmove(from_, from_ + k, sizeof(uint64_t) * (size_t)(*n - k));
    *n -= k;
}

/* The sender of the frame evsil_bus_recv returned last: UDP address and port, 0 where the bus names none. */
static uint64_t sender_of(const evsil_bus *bus) {
    return bus->kind == KIND_UDP ? ((uint64_t)ntohl(bus->rx_addr) << 16 | bus->rx_port) : 0;
}

static int lockstep(evsil_bus *bus, const evsil_run_opts *o, evsil_tick_fn tick, void *user, evsil_run_stats *st,
                    us_hist *work) {
    evsil_frame pending[MAX_PENDING], out[MAX_OUT + 1];
    uint64_t pending_from[MAX_PENDING]; /* who sent each (UDP), as sender_of */
    int n_pending = 0;
    /* The plant's address, fixed by its first SIL_Tick this follower accepts (docs/protocol.md, Sender
     * address): from then on every frame of another sender is foreign. 0: not yet, or SocketCAN. */
    uint64_t plant = 0;
    bool stale_told = false;
    uint64_t expect = 0;           /* the next tick index accepted */
    bool started = false;
    tick_marker marker = {0};
    double marker_at = 0, t0 = mono_s(), next_hello = 0;
    /* The peer timeout counts from the plant's last marker of this session (or from our last ack):
     * no other frame, of another bench or a stray sender, keeps the follower waiting. */
    double last_heard = t0;
    bool send_warned = false;
    for (;;) {
        if (stop_signal) {
            set_reason(st, started ? "signal" : "signal before the first tick");
            return 0;
        }
        double now = mono_s();
        if (!started && now >= next_hello) {
            if (now - t0 > o->start_timeout_s) {
                set_reason(st, "no SIL_Tick 0 of session %04x within %.0f s on %s", o->session, o->start_timeout_s,
                           bus->desc);
                fprintf(stderr, "evsil: %s\n", st->exit_reason);
                return 1;
            }
            evsil_frame hello = ack_frame(o->session, 0xFFFFFFFFu, 0);
            if (send_run_frame(bus, &hello, &send_warned) == 0) st->hello_sent++;
            next_hello = now + 0.05;
        }
        /* A marker and all the frames it announces: run the tick. */
        if (marker.ok && (n_pending >= marker.frames || now - marker_at > 0.25)) {
            int n_in = n_pending < marker.frames ? n_pending : marker.frames;
            if (n_in < marker.frames) {
                fprintf(stderr, "evsil: tick %u: %d of %u announced frames arrived\n", marker.index, n_in,
                        marker.frames);
                st->lockstep_missing_frames += (uint64_t)(marker.frames - n_in);
            }
            double w0 = mono_s();
            int n = tick(user, marker.index, pending, n_in, out, MAX_OUT);
            if (n < 0) n = 0;
            if (n > MAX_OUT) n = MAX_OUT;
            out[n] = ack_frame(o->session, marker.index, n);
            for (int i = 0; i <= n; i++) send_run_frame(bus, &out[i], &send_warned);
            last_heard = mono_s();
            hist_add(work, (last_heard - w0) * 1e6);
            st->ticks++;
            st->sim_time_s = marker.index * 0.01;
            drop_oldest(pending, pending_from, &n_pending, n_in);
            if (marker.end) {
                set_reason(st, "scenario end");
                return 0;
            }
            expect = (uint64_t)marker.index + 1;
            marker.ok = false;
            continue;
        }
        int wait_ms = started ? (marker.ok ? 5 : 100) : 10;
        evsil_frame f;
        int r = evsil_bus_recv(bus, &f, wait_ms);
        if (r < 0) {
            set_reason(st, "bus %s: %s", bus->desc, strerror(errno));
            fprintf(stderr, "evsil: %s\n", st->exit_reason);
            return 1;
        }
        /* Checked whatever arrived: other traffic (another session, foreign frames) must not keep a
         * follower waiting for a plant that is gone. */
        if (started && mono_s() - last_heard > o->peer_timeout_s) {
            set_reason(st, "the plant was silent for %.0f s (waiting for tick %llu)", o->peer_timeout_s,
                       (unsigned long long)expect);
            fprintf(stderr, "evsil: %s\n", st->exit_reason);
            return 1;
        }
        if (r == 0) continue;
        uint64_t from = sender_of(bus);
        if (plant && from && from != plant && !f.extended && (f.id == EVSIL_ID_SIL_TICK || from_plant(f.id))) {
            /* The plant's IDs (and its marker) from another sender: another bench, a spoofer, a replay. (The
             * recorder's SIL_RecorderAck, and IDs the VCU does not read, are ignored below, as evsil's VCU
             * does not receive them at all.) */
            st->foreign_frames++;
            continue;
        }
        if (f.id == EVSIL_ID_SIL_TICK && !foreign_protocol(&f, o->session)) {
            tick_marker m = decode_tick(&f);
            if (m.index != expect || marker.ok) { st->stray_markers++; continue; }
            if (!plant && from) {
                /* The plant is who sent this marker; what other senders put in the queue before is foreign. */
                plant = from;
                int w = 0;
                for (int i = 0; i < n_pending; i++) { /* (only plant-ID frames are pending) */
                    if (pending_from[i] && pending_from[i] != plant) { st->foreign_frames++; continue; }
                    pending[w] = pending[i];
                    pending_from[w++] = pending_from[i];
                }
                n_pending = w;
            }
            if (n_pending > m.frames) {
                /* The tick's frames are the newest TickFrames (they come before its marker, or just after);
                 * older ones are not this tick's: a late frame of an earlier tick, or another sender's on the
                 * plant's IDs where the bus cannot tell. Taken, they would shift every later tick's input. */
                int extra = n_pending - m.frames;
                if (!stale_told && started) {
                    fprintf(stderr, "evsil: tick %u: %d plant frames more than its SIL_Tick announced were waiting: "
                                    "the oldest (late, or another sender's on the plant's IDs) are dropped "
                                    "(stale_frames in the report; said once)\n", m.index, extra);
                    stale_told = true;
                }
                drop_oldest(pending, pending_from, &n_pending, extra);
                st->stale_frames += (uint64_t)extra;
            }
            started = true;
            marker = m;
            marker_at = mono_s();
            last_heard = marker_at;
        } else if (foreign_protocol(&f, o->session)) {
            st->foreign_frames++;
        } else if (from_plant(f.id) && !f.extended) {
            keep(pending, pending_from, &n_pending, &f, from, st);
        } else {
            st->rx_ignored++;
        }
    }
}

/* Ties the run to the evsil run that started it (evsil_die_with_launcher): 0, or 2 (the exit reason set,
 * said on stderr) when that launcher is already gone. */
static int tie_to_launcher(evsil_run_stats *st) {
    char why[160];
    if (evsil_die_with_launcher(why, sizeof why) == 0) return 0;
    set_reason(st, "%s", why);
    fprintf(stderr, "evsil: %s\n", why);
    return 2;
}

int evsil_run_lockstep(evsil_bus *bus, const evsil_run_opts *o, evsil_tick_fn tick, void *user) {
    install_signals();
    evsil_run_stats local, *st = o->stats ? o->stats : &local;
    memset(st, 0, sizeof *st);
    us_hist work = {calloc(HIST_BINS, sizeof(uint32_t)), 0, 0}, late = {NULL, 0, 0};
    int rc = tie_to_launcher(st);
    if (rc == 0) rc = lockstep(bus, o, tick, user, st, &work);
    finish_run(bus, o, st, "lockstep", &work, &late);
    free(work.bins);
    return rc;
}

/* ns from now until t (negative: t has passed). */
static int64_t ns_until(const struct timespec *t) {
    return (int64_t)t->tv_sec * 1000000000LL + t->tv_nsec - mono_ns();
}

static void ts_from_ns(struct timespec *t, int64_t ns) {
    t->tv_sec = (time_t)(ns / 1000000000LL);
    t->tv_nsec = (long)(ns % 1000000000LL);
}

/* Frames read per period at most (a flood must not starve the ticks). */
#define RT_DRAIN_MAX 4096

int evsil_run_realtime(evsil_bus *bus, const evsil_run_opts *o, evsil_tick_fn tick, void *user) {
    install_signals();
    evsil_run_stats local, *st = o->stats ? o->stats : &local;
    memset(st, 0, sizeof *st);
    us_hist work = {calloc(HIST_BINS, sizeof(uint32_t)), 0, 0}, late = {calloc(HIST_BINS, sizeof(uint32_t)), 0, 0};
    evsil_frame pending[MAX_PENDING], out[MAX_OUT];
    int n_pending = 0, rc = 0;
    uint64_t index = 0;
    bool end = false, warned = false, send_warned = false;
    int64_t next_ns = mono_ns();
    struct timespec next;
    set_reason(st, "signal");
    if ((rc = tie_to_launcher(st)) != 0) goto done;
    while (!stop_signal) {
        next_ns += TICK_NS;
        ts_from_ns(&next, next_ns);
        /* What is queued now, without waiting (a tick that ran late still gets the plant's latest
         * frames), then what arrives until the tick instant. */
        for (int got = 0; got < RT_DRAIN_MAX && !stop_signal;) {
            int64_t left = ns_until(&next);
            int wait_ms = left > 0 ? (int)(left / 1000000) : 0;
            evsil_frame f;
            int r = evsil_bus_recv(bus, &f, wait_ms);
            if (r < 0) {
                set_reason(st, "bus %s: %s", bus->desc, strerror(errno));
                fprintf(stderr, "evsil: %s\n", st->exit_reason);
                rc = 1;
                goto done;
            }
            if (r == 0) {
                if (wait_ms == 0) break;
                continue;
            }
            got++;
            if (f.id == EVSIL_ID_SIL_TICK && !foreign_protocol(&f, o->session)) {
                tick_marker m = decode_tick(&f);
                index = m.index; /* the plant's clock: scenario time */
                end = end || m.end;
            } else if (foreign_protocol(&f, o->session)) {
                st->foreign_frames++;
            } else if (from_plant(f.id) && !f.extended) {
                keep(pending, NULL, &n_pending, &f, 0, st); /* the newest are the ones worth having */
            } else {
                st->rx_ignored++;
            }
        }
        if (stop_signal) break;
        clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &next, NULL);
        int64_t woke = mono_ns(), late_ns = woke - next_ns;
        hist_add(&late, (double)late_ns / 1000.0);
        if (late_ns >= TICK_NS) {
            /* A whole period or more late (a long tick, a stall): the ticks in between are skipped
             * and the grid starts again from now, rather than running them back to back. */
            st->deadline_misses += (uint64_t)(late_ns / TICK_NS);
            next_ns = woke;
        }
        int n = tick(user, index, pending, n_pending, out, MAX_OUT);
        for (int i = 0; i < n && i < MAX_OUT; i++) send_run_frame(bus, &out[i], &send_warned);
        int64_t took = mono_ns() - woke;
        hist_add(&work, (double)took / 1000.0);
        if (took >= TICK_NS) {
            st->overruns++;
            if (!warned) {
                fprintf(stderr, "evsil: tick %llu took %.1f ms, more than the 10 ms period: later ticks start late "
                                "or are skipped (counted as overruns and deadline_misses in the report)\n",
                        (unsigned long long)st->ticks, (double)took / 1e6);
                warned = true;
            }
        }
        n_pending = 0;
        st->ticks++;
        st->sim_time_s = index * 0.01;
        if (end) { set_reason(st, "scenario end"); break; }
        if (o->max_ticks && st->ticks >= o->max_ticks) { set_reason(st, "max ticks"); break; }
    }
done:
    finish_run(bus, o, st, "realtime", &work, &late);
    free(work.bins);
    free(late.bins);
    return rc;
}

/* tubeherd robot link, the robot's side: see th_robot.h and docs/protocol.md. */
#include "th_robot.h"

#include <math.h>
#include <string.h>

#include "th_sha256.h"

enum { KIND_COMMAND = 1, KIND_STATUS = 2, KIND_NACK = 3 };
enum { FLAG_STOP = 1, FLAG_HELLO = 2 };
enum { ST_WATCHDOG = 1, ST_ODOMETRY = 2, ST_BATTERY = 4, ST_CLIPPED = 8 };

static uint16_t get16(const uint8_t *p) { return (uint16_t)(p[0] | (p[1] << 8)); }
static uint32_t get32(const uint8_t *p) {
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}
static uint64_t get64(const uint8_t *p) { return (uint64_t)get32(p) | ((uint64_t)get32(p + 4) << 32); }
static float getf(const uint8_t *p) {
    uint32_t u = get32(p);
    float f;
    memcpy(&f, &u, 4); /* IEEE-754 single, as on AVR, ARM and x86 */
    return f;
}
static void put16(uint8_t *p, uint16_t v) { p[0] = (uint8_t)v; p[1] = (uint8_t)(v >> 8); }
static void put32(uint8_t *p, uint32_t v) {
    p[0] = (uint8_t)v; p[1] = (uint8_t)(v >> 8); p[2] = (uint8_t)(v >> 16); p[3] = (uint8_t)(v >> 24);
}
static void put64(uint8_t *p, uint64_t v) { put32(p, (uint32_t)v); put32(p + 4, (uint32_t)(v >> 32)); }
static void putf(uint8_t *p, float f) {
    uint32_t u;
    memcpy(&u, &f, 4);
    put32(p, u);
}

static int tag_ok(const th_robot *r, const uint8_t *pkt, size_t body) {
    uint8_t mac[32], diff = 0;
    int i;
    th_hmac_sha256(r->key, r->key_len, pkt, body, mac);
    for (i = 0; i < 32; i++) diff |= (uint8_t)(mac[i] ^ pkt[body + i]); /* constant time */
    return diff == 0;
}

void th_robot_init(th_robot *r, uint8_t robot, const uint8_t *key, size_t key_len,
                   uint32_t session, th_limits lim) {
    memset(r, 0, sizeof *r);
    r->robot = robot;
    r->key = key;
    r->key_len = key_len;
    r->session = session;
    r->lim = lim;
    r->battery = NAN;
}

static float clampf(float x, float lo, float hi) { return x < lo ? lo : (x > hi ? hi : x); }

static size_t status(th_robot *r, uint64_t now_us, uint64_t ack, uint8_t *out) {
    uint8_t flags = 0;
    uint32_t c[8];
    int i;
    memcpy(c, &r->count, sizeof c);
    if (r->watchdog_stopped) flags |= ST_WATCHDOG;
    if (r->clipped) flags |= ST_CLIPPED;
    if (!isnan(r->battery)) flags |= ST_BATTERY;
    if (r->have_odometry) flags |= ST_ODOMETRY;
    out[0] = 'T'; out[1] = 'H'; out[2] = TH_VERSION; out[3] = KIND_STATUS;
    out[4] = r->robot; out[5] = flags; put16(out + 6, 0);
    put64(out + 8, ack);
    put32(out + 16, r->session);
    put64(out + 20, now_us);
    putf(out + 28, r->battery);
    putf(out + 32, r->odo_x); putf(out + 36, r->odo_y); putf(out + 40, r->odo_th);
    putf(out + 44, r->v_out); putf(out + 48, r->w_out);
    for (i = 0; i < 8; i++) put32(out + 52 + 4 * i, c[i]);
    th_hmac_sha256(r->key, r->key_len, out, 84, out + 84);
    return TH_STATUS_SIZE;
}

static int judge(th_robot *r, const uint8_t *p, size_t len, uint64_t now_us) {
    uint8_t flags;
    uint16_t life_ms;
    uint64_t seq, sent;
    float v, w;
    int64_t d, offset;
    if (len != TH_COMMAND_SIZE || p[0] != 'T' || p[1] != 'H' || p[2] != TH_VERSION ||
        p[3] != KIND_COMMAND)
        return TH_MALFORMED;
    if (p[4] != r->robot) return TH_FOREIGN;
    if (!tag_ok(r, p, TH_COMMAND_SIZE - 32)) return TH_UNAUTHENTICATED;
    flags = p[5];
    life_ms = get16(p + 6);
    seq = get64(p + 8);
    sent = get64(p + 20);
    v = getf(p + 28);
    w = getf(p + 32);
    if (!isfinite(v) || !isfinite(w) || life_ms == 0 || life_ms > TH_MAX_LIFETIME_MS ||
        (flags & ~(FLAG_STOP | FLAG_HELLO)))
        return TH_MALFORMED;
    if (flags & FLAG_HELLO) return TH_HELLO;
    if (get32(p + 16) != r->session) return TH_SESSION;
    if (r->have_top && seq <= r->top) {
        uint64_t back = r->top - seq;
        int seen = back < TH_WINDOW && ((r->window >> back) & 1u);
        return seen ? TH_REPLAYED : TH_OUT_OF_ORDER;
    }
    /* Staleness without a shared clock: d = robot clock - host clock at sending; its
     * minimum over accepted packets (allowed to creep up by 200 ppm of the time
     * between them, the clocks' drift) is the link's base delay; a packet later than
     * that by more than its lifetime is stale. */
    d = (int64_t)(now_us - sent);
    offset = d;
    if (r->have_offset) {
        int64_t creep = (int64_t)((now_us - r->last_accept_us) / 5000u);
        if (r->offset + creep < d) offset = r->offset + creep;
    }
    if (d - offset > (int64_t)life_ms * 1000) return TH_STALE;
    if (!r->have_top) {
        r->window = 1;
    } else {
        uint64_t shift = seq - r->top;
        r->window = shift < TH_WINDOW ? ((r->window << shift) | 1u) : 1u;
    }
    r->have_top = 1;
    r->top = seq;
    r->have_offset = 1;
    r->offset = offset;
    r->last_accept_us = now_us;
    return TH_ACCEPTED;
}

int th_robot_receive(th_robot *r, const uint8_t *pkt, size_t len, uint64_t now_us,
                     uint8_t *reply, size_t *reply_len) {
    int verdict = judge(r, pkt, len, now_us);
    *reply_len = 0;
    switch (verdict) {
        case TH_ACCEPTED: r->count.accepted++; break;
        case TH_MALFORMED: r->count.malformed++; break;
        case TH_FOREIGN: r->count.foreign++; break;
        case TH_UNAUTHENTICATED: r->count.unauthenticated++; break;
        case TH_SESSION: r->count.session++; break;
        case TH_REPLAYED: r->count.replayed++; break;
        case TH_OUT_OF_ORDER: r->count.out_of_order++; break;
        case TH_STALE: r->count.stale++; break;
        default: break;
    }
    if (verdict == TH_ACCEPTED) {
        float v = getf(pkt + 28), w = getf(pkt + 32);
        float vc = clampf(v, -r->lim.v_max, r->lim.v_max);
        float wc = clampf(w, -r->lim.w_max, r->lim.w_max);
        r->clipped = vc != v || wc != w;
        if (pkt[5] & FLAG_STOP) {
            r->v_target = r->w_target = r->v_out = r->w_out = 0.0f;
        } else {
            r->v_target = vc;
            r->w_target = wc;
        }
        r->have_deadline = 1;
        r->deadline_us = now_us + (uint64_t)get16(pkt + 6) * 1000u;
        r->watchdog_stopped = 0;
        *reply_len = status(r, now_us, get64(pkt + 8), reply);
    } else if (verdict == TH_HELLO) {
        /* A hello moves nothing; answered at most 20 times a second. */
        if (!r->have_hello || now_us - r->last_hello_us >= 50000u) {
            r->have_hello = 1;
            r->last_hello_us = now_us;
            *reply_len = status(r, now_us, get64(pkt + 8), reply);
        }
    } else if (verdict == TH_UNAUTHENTICATED) {
        /* Say so (unsigned, at most twice a second): the host's key is not ours. */
        if (!r->have_nack || now_us - r->last_nack_us >= 500000u) {
            r->have_nack = 1;
            r->last_nack_us = now_us;
            reply[0] = 'T'; reply[1] = 'H'; reply[2] = TH_VERSION; reply[3] = KIND_NACK;
            reply[4] = r->robot; reply[5] = TH_UNAUTHENTICATED; put16(reply + 6, 0);
            *reply_len = TH_NACK_SIZE;
        }
    }
    return verdict;
}

static float ramp(float x, float target, float step) {
    return clampf(target, x - step, x + step);
}

void th_robot_tick(th_robot *r, uint64_t now_us, float dt, float *v, float *w) {
    uint64_t step_us = (uint64_t)(dt * 1e6f + 0.5f);
    if (!r->have_deadline || now_us + step_us > r->deadline_us) {
        if (r->have_deadline) r->watchdog_stopped = 1;
        r->v_target = r->w_target = r->v_out = r->w_out = 0.0f;
    } else {
        r->v_out = ramp(r->v_out, r->v_target, r->lim.a_max * dt);
        r->w_out = ramp(r->w_out, r->w_target, r->lim.alpha_max * dt);
    }
    *v = r->v_out;
    *w = r->w_out;
}

size_t th_cobs_encode(const uint8_t *in, size_t n, uint8_t *out) {
    size_t o = 1, code_at = 0, i;
    uint8_t code = 1;
    for (i = 0; i < n; i++) {
        if (in[i] == 0) {
            out[code_at] = code;
            code_at = o++;
            code = 1;
        } else {
            out[o++] = in[i];
            if (++code == 255) {
                out[code_at] = code;
                code_at = o++;
                code = 1;
            }
        }
    }
    out[code_at] = code;
    out[o++] = 0;
    return o;
}

long th_cobs_decode(const uint8_t *in, size_t n, uint8_t *out, size_t cap) {
    size_t i = 0, o = 0, j;
    if (n == 0) return -1;
    while (i < n) {
        uint8_t code = in[i];
        if (code == 0 || i + code > n) return -1;
        for (j = 1; j < code; j++) {
            if (in[i + j] == 0 || o >= cap) return -1;
            out[o++] = in[i + j];
        }
        i += code;
        if (code < 255 && i < n) {
            if (o >= cap) return -1;
            out[o++] = 0;
        }
    }
    return (long)o;
}

size_t th_robot_sizeof(void) { return sizeof(th_robot); }

void th_robot_counters(const th_robot *r, uint32_t out[8]) {
    memcpy(out, &r->count, 8 * sizeof(uint32_t));
}

void th_robot_output(const th_robot *r, float out[2]) {
    out[0] = r->v_out;
    out[1] = r->w_out;
}

int th_robot_watchdog_stopped(const th_robot *r) { return r->watchdog_stopped; }

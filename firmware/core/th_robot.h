/* tubeherd robot link, protocol version 1: the robot's side (docs/protocol.md).
 *
 * Portable C99 for a robot's microcontroller; no allocation, no clock of its own: the
 * caller passes its time in microseconds. th_robot_receive() judges one packet and
 * writes the reply to send back (a status, a nack, or nothing); th_robot_tick() gives
 * the motors' (v, w) for the next step: the accepted command within the ramp, or a
 * stop when the command's lifetime ends within the step (the watchdog). The same
 * rules as tubeherd.plants.hardware.protocol.RobotEndpoint, checked against it by
 * tests/test_firmware.py.
 */
#ifndef TH_ROBOT_H
#define TH_ROBOT_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define TH_VERSION 1
#define TH_COMMAND_SIZE 68
#define TH_STATUS_SIZE 116
#define TH_NACK_SIZE 8
#define TH_MAX_LIFETIME_MS 1000
#define TH_WINDOW 64

enum th_verdict {
    TH_ACCEPTED = 0,
    TH_HELLO = 1,
    TH_MALFORMED = 2,
    TH_FOREIGN = 3,
    TH_UNAUTHENTICATED = 4,
    TH_SESSION = 5,
    TH_REPLAYED = 6,
    TH_OUT_OF_ORDER = 7,
    TH_STALE = 8
};

typedef struct {
    float v_max;     /* m/s */
    float w_max;     /* rad/s */
    float a_max;     /* m/s^2 */
    float alpha_max; /* rad/s^2 */
} th_limits;

/* In the order of the status packet. */
typedef struct {
    uint32_t accepted, malformed, foreign, unauthenticated, session, replayed, out_of_order,
        stale;
} th_counters;

typedef struct {
    uint8_t robot;
    const uint8_t *key;
    size_t key_len;
    uint32_t session;
    th_limits lim;
    th_counters count;
    int have_top;
    uint64_t top, window;
    int have_offset;
    int64_t offset;
    uint64_t last_accept_us;
    float v_target, w_target, v_out, w_out;
    int have_deadline;
    uint64_t deadline_us;
    int watchdog_stopped, clipped;
    float battery; /* V; NaN when not measured */
    float odo_x, odo_y, odo_th;
    int have_odometry;
    int have_nack, have_hello;
    uint64_t last_nack_us, last_hello_us;
} th_robot;

void th_robot_init(th_robot *r, uint8_t robot, const uint8_t *key, size_t key_len,
                   uint32_t session, th_limits lim);
/* Judge one packet at robot time now_us; the reply (up to TH_STATUS_SIZE bytes) goes
 * to reply and its length to *reply_len (0: none). Returns an enum th_verdict. */
int th_robot_receive(th_robot *r, const uint8_t *pkt, size_t len, uint64_t now_us,
                     uint8_t *reply, size_t *reply_len);
/* The motors' (v, w) for the step [now_us, now_us + dt]. */
void th_robot_tick(th_robot *r, uint64_t now_us, float dt, float *v, float *w);

/* COBS framing for serial radios: encode n bytes into out (n + n/254 + 2 bytes, the
 * 0 delimiter included); decode one frame (without its delimiter), -1 if invalid. */
size_t th_cobs_encode(const uint8_t *in, size_t n, uint8_t *out);
long th_cobs_decode(const uint8_t *in, size_t n, uint8_t *out, size_t cap);

/* For host-side tests through a foreign function interface. */
size_t th_robot_sizeof(void);
void th_robot_counters(const th_robot *r, uint32_t out[8]);
void th_robot_output(const th_robot *r, float out[2]);
int th_robot_watchdog_stopped(const th_robot *r);

#ifdef __cplusplus
}
#endif

#endif

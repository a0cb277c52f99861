// tubeherd robot link, version 1, for a Mona robot (ATmega328P, Arduino-compatible)
// behind a transparent serial radio on its UART (an XBee or HC-12 at 115200 bit/s;
// the host uses link kind "serial"). docs/protocol.md describes the protocol.
//
// Build: copy firmware/core/*.c and *.h into this sketch's src/ folder, make key.h
// from key.h.example, set ROBOT_ID (1 or 2), check the motor pins and the wheel
// constants below against your board, then build and upload with the Arduino IDE or
// arduino-cli (board: Arduino Pro Mini 3.3 V / ATmega328P).
//
// What it does: every byte from the radio goes to a COBS frame reader; each frame is
// judged by the core (th_robot_receive: format, robot id, HMAC-SHA256, session,
// sequence, staleness) and the reply goes back; every 5 ms th_robot_tick gives the
// wheels' (v, w), which is a stop once a command's lifetime (0.3 s by default) has
// run out without a newer valid one: the watchdog. The session (sent in each status)
// is an EEPROM boot counter, so commands recorded before a reboot are refused after it.
//
// Not tested on a robot: the core is built and tested on the host against the Python
// implementation (tests/test_firmware.py); this file only adds the Arduino I/O.

#include <EEPROM.h>

#include "key.h"
#include "src/th_robot.h"

#ifndef ROBOT_ID
#define ROBOT_ID 1
#endif

// Mona's motor driver pins (check your board's schematic).
static const int RIGHT_PWM = 10, RIGHT_DIR = 5, LEFT_PWM = 9, LEFT_DIR = 6;
static const int BATTERY_PIN = A7;         // through a 1:2 divider
static const float WHEEL_BASE = 0.080f;    // m, between the wheels' contact points
static const float WHEEL_SPEED_MAX = 0.30f; // m/s at PWM 255 (calibrate)
static const unsigned long TICK_US = 5000;  // the motor step

static th_robot robot;
static uint8_t frame[96], packet[96], reply[TH_STATUS_SIZE], encoded[TH_STATUS_SIZE + 4];
static size_t frame_n = 0;
static bool frame_skip = false;
static uint32_t last_micros = 0, micros_high = 0;
static uint64_t next_tick = 0, next_battery = 0;

static uint64_t now_us() {  // micros() extended past its 71-minute wrap
  uint32_t m = micros();
  if (m < last_micros) micros_high++;
  last_micros = m;
  return ((uint64_t)micros_high << 32) | m;
}

static uint32_t boot_session() {
  uint32_t boots;
  EEPROM.get(0, boots);
  boots++;
  EEPROM.put(0, boots);
  uint32_t s = (boots << 8) ^ (uint32_t)(analogRead(A6) & 0xFF);
  return s ? s : 1;
}

static void wheel(int pwm_pin, int dir_pin, float speed) {
  float duty = speed / WHEEL_SPEED_MAX;
  if (duty > 1.0f) duty = 1.0f;
  if (duty < -1.0f) duty = -1.0f;
  digitalWrite(dir_pin, duty >= 0 ? HIGH : LOW);
  analogWrite(pwm_pin, (int)(fabs(duty) * 255.0f + 0.5f));
}

static void drive(float v, float w) {  // unicycle (v, w) to the two wheels
  wheel(RIGHT_PWM, RIGHT_DIR, v + w * WHEEL_BASE / 2);
  wheel(LEFT_PWM, LEFT_DIR, v - w * WHEEL_BASE / 2);
}

static void on_frame() {
  long n = th_cobs_decode(frame, frame_n, packet, sizeof packet);
  if (n < 0) n = 0;  // judged malformed below
  size_t reply_n = 0;
  th_robot_receive(&robot, packet, (size_t)n, now_us(), reply, &reply_n);
  if (reply_n) {
    size_t m = th_cobs_encode(reply, reply_n, encoded);
    Serial.write(encoded, m);
  }
}

void setup() {
  pinMode(RIGHT_PWM, OUTPUT);
  pinMode(RIGHT_DIR, OUTPUT);
  pinMode(LEFT_PWM, OUTPUT);
  pinMode(LEFT_DIR, OUTPUT);
  drive(0, 0);
  Serial.begin(115200);
  // The robot's own limits: whatever the host sends, no more than this.
  th_limits lim = {0.15f, 0.4f, 1.0f, 4.0f};
  th_robot_init(&robot, ROBOT_ID, TH_KEY, sizeof TH_KEY, boot_session(), lim);
}

void loop() {
  while (Serial.available() > 0) {
    uint8_t b = (uint8_t)Serial.read();
    if (b == 0) {
      if (!frame_skip && frame_n) on_frame();
      frame_n = 0;
      frame_skip = false;
    } else if (!frame_skip) {
      if (frame_n < sizeof frame) frame[frame_n++] = b;
      else frame_skip = true;  // too long for any packet: dropped
    }
  }
  uint64_t t = now_us();
  if (t >= next_tick) {
    float v, w;
    th_robot_tick(&robot, t, TICK_US * 1e-6f, &v, &w);
    drive(v, w);
    next_tick = t + TICK_US;
  }
  if (t >= next_battery) {
    robot.battery = analogRead(BATTERY_PIN) * (3.3f / 1023.0f) * 2.0f;
    next_battery = t + 1000000ULL;
  }
}

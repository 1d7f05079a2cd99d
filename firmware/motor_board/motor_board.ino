// Alpha-N motor board: two H-bridge channels, two encoders, the serial protocol of
// docs/serial-motor-protocol.md (version 1), and a link watchdog.
//
// Target: Arduino Uno / Nano (ATmega328P, 16 MHz). H-bridge: L298N or TB6612 style, per
// wheel one PWM (enable) input and two direction inputs IN1/IN2.
//
// Wiring (change the pin constants below to suit; encoders must stay on PD2..PD7):
//   left  PWM D9   IN1 A0  IN2 A1  encoder A D2  encoder B D4
//   right PWM D10  IN1 A2  IN2 A3  encoder A D3  encoder B D5
// Put 10k pull-downs on both PWM inputs: while this MCU resets its pins float, and a
// floating enable input can turn a motor on.
//
// Safety: no valid frame from the host for LINK_TIMEOUT_MS -> both outputs off (coast),
// flag LINK_WATCHDOG, until the next SET_SPEED. The AVR hardware watchdog resets the board
// if the main loop ever hangs (the host then sees FLAG_BOOT and counts from 0).

#include <Arduino.h>
#include <avr/interrupt.h>
#include <avr/wdt.h>

// ----------------------------------------------------------------------------- settings
#define BAUD 115200UL
#define TELEMETRY_PERIOD_US 10000UL  // 100 Hz
#define LINK_TIMEOUT_MS 250UL
#define EDGE_STALE_US 500000UL        // older last edge: interval reported as 0 (unknown)
#define LEFT_QUADRATURE 0             // 1: A/B quadrature (x4), 0: slot sensor on A (x2)
#define RIGHT_QUADRATURE 0
#define FAULT_PIN -1                  // H-bridge fault output (active low), -1: none

static const uint8_t PWM_PIN[2] = {9, 10};
static const uint8_t IN1_PIN[2] = {A0, A2};
static const uint8_t IN2_PIN[2] = {A1, A3};
// encoder channels as bit numbers of PORTD (PD2 = D2 ...); all on one pin-change interrupt
static const uint8_t ENC_A_BIT[2] = {2, 3};
static const uint8_t ENC_B_BIT[2] = {4, 5};
static const uint8_t QUADRATURE[2] = {LEFT_QUADRATURE, RIGHT_QUADRATURE};

// ----------------------------------------------------------------------------- protocol
#define SYNC0 0xAA
#define SYNC1 0x55
#define MAX_PAYLOAD 64
#define MSG_SET_SPEED 0x01
#define MSG_STOP 0x02
#define MSG_PING 0x03
#define MSG_TELEMETRY 0x81
#define TELEMETRY_LEN 29

#define FLAG_LINK_WATCHDOG 0x01
#define FLAG_HOST_STOP 0x02
#define FLAG_BOOT 0x04
#define FLAG_RX_ERROR 0x08
#define FLAG_FAULT 0x10

// ----------------------------------------------------------------------------- encoder state
// Written by the ISR, read by loop() with interrupts off (32-bit values are not atomic on AVR).
static volatile int32_t g_counts[2];
static volatile uint32_t g_last_edge_us[2];
static volatile uint32_t g_interval_us[2];
static volatile uint8_t g_edges_seen[2];  // 0, 1 or 2 (saturating): an interval needs two
static volatile int8_t g_direction[2] = {1, 1};  // last nonzero commanded sign (slot mode)
static volatile uint8_t g_state[2];
static volatile uint16_t g_encoder_errors[2];

// Quadrature table, index (previous << 2) | new with state = A << 1 | B; forward is A
// leading B: 00 -> 10 -> 11 -> 01. 2 marks an impossible step (an edge was missed).
static const int8_t QDEC[16] = {
    0, -1, 1, 2,
    1, 0, 2, -1,
    -1, 2, 0, 1,
    2, 1, -1, 0,
};

static inline void encoder_edge(uint8_t w, uint8_t pins, uint32_t now) {
  uint8_t a = (pins >> ENC_A_BIT[w]) & 1;
  uint8_t b = QUADRATURE[w] ? (pins >> ENC_B_BIT[w]) & 1 : 0;
  uint8_t state = (a << 1) | b;
  uint8_t previous = g_state[w];
  if (state == previous) return;  // the change was on the other wheel's pins
  g_state[w] = state;
  int8_t step;
  if (QUADRATURE[w]) {
    step = QDEC[(previous << 2) | state];
    if (step == 2) {
      g_encoder_errors[w]++;
      g_edges_seen[w] = 0;  // the count is unsure here: no interval across this step
      return;
    }
  } else {
    step = g_direction[w];
  }
  g_counts[w] += step;
  if (g_edges_seen[w]) g_interval_us[w] = now - g_last_edge_us[w];  // unsigned: wrap-safe
  if (g_edges_seen[w] < 2) g_edges_seen[w]++;
  g_last_edge_us[w] = now;
}

ISR(PCINT2_vect) {
  uint32_t now = micros();
  uint8_t pins = PIND;
  encoder_edge(0, pins, now);
  encoder_edge(1, pins, now);
}

// ----------------------------------------------------------------------------- outputs
static int16_t g_duty[2];  // applied, permille
static uint8_t g_flags = FLAG_BOOT;
static uint16_t g_rx_errors;
static uint32_t g_last_rx_ms;
static uint8_t g_link_seen;  // a valid frame has arrived since boot

static void apply_output(uint8_t w, int16_t permille) {
  if (permille > 1000) permille = 1000;
  if (permille < -1000) permille = -1000;
  g_duty[w] = permille;
  uint8_t pwm = (uint8_t)(((int32_t)abs(permille) * 255L + 500L) / 1000L);
  if (permille > 0) {
    digitalWrite(IN2_PIN[w], LOW);  // lower first: never both high (brake) on the way
    digitalWrite(IN1_PIN[w], HIGH);
    g_direction[w] = 1;
  } else if (permille < 0) {
    digitalWrite(IN1_PIN[w], LOW);
    digitalWrite(IN2_PIN[w], HIGH);
    g_direction[w] = -1;
  } else {
    digitalWrite(IN1_PIN[w], LOW);  // coast
    digitalWrite(IN2_PIN[w], LOW);
  }
  analogWrite(PWM_PIN[w], pwm);
}

static void stop_outputs() {
  apply_output(0, 0);
  apply_output(1, 0);
}

// ----------------------------------------------------------------------------- CRC, framing
static uint16_t crc16_update(uint16_t crc, uint8_t byte) {
  crc ^= (uint16_t)byte << 8;
  for (uint8_t i = 0; i < 8; i++) {
    crc = (crc & 0x8000) ? (uint16_t)((crc << 1) ^ 0x1021) : (uint16_t)(crc << 1);
  }
  return crc;
}

static void put16(uint8_t *p, uint16_t v) {
  p[0] = v & 0xFF;
  p[1] = v >> 8;
}

static void put32(uint8_t *p, uint32_t v) {
  for (uint8_t i = 0; i < 4; i++) p[i] = (v >> (8 * i)) & 0xFF;
}

static void send_frame(uint8_t type, const uint8_t *payload, uint8_t len) {
  uint8_t head[4] = {SYNC0, SYNC1, type, len};
  uint16_t crc = 0xFFFF;
  crc = crc16_update(crc, type);
  crc = crc16_update(crc, len);
  for (uint8_t i = 0; i < len; i++) crc = crc16_update(crc, payload[i]);
  uint8_t tail[2];
  put16(tail, crc);
  Serial.write(head, 4);
  Serial.write(payload, len);
  Serial.write(tail, 2);
}

// ----------------------------------------------------------------------------- receiving
enum RxState : uint8_t { WAIT_SYNC0, WAIT_SYNC1, WAIT_TYPE, WAIT_LEN, IN_PAYLOAD, WAIT_CRC_LO, WAIT_CRC_HI };
static RxState g_rx_state = WAIT_SYNC0;
static uint8_t g_rx_type, g_rx_len, g_rx_pos;
static uint8_t g_rx_buf[MAX_PAYLOAD];
static uint16_t g_rx_crc;

static void reject_frame() {
  g_rx_errors++;
  g_flags |= FLAG_RX_ERROR;
  g_rx_state = WAIT_SYNC0;
}

static int16_t get16(const uint8_t *p) { return (int16_t)((uint16_t)p[0] | ((uint16_t)p[1] << 8)); }

static void on_frame(uint8_t type, const uint8_t *payload, uint8_t len) {
  if (type == MSG_SET_SPEED && len == 4) {
    apply_output(0, get16(payload));
    apply_output(1, get16(payload + 2));
    g_flags &= ~(FLAG_LINK_WATCHDOG | FLAG_HOST_STOP | FLAG_BOOT);
  } else if (type == MSG_STOP && len == 0) {
    stop_outputs();
    g_flags |= FLAG_HOST_STOP;
  } else if (type == MSG_PING && len == 0) {
    // nothing to do but refresh the watchdog
  } else {
    reject_frame();  // unknown type or wrong size: does not count as a live host
    return;
  }
  g_last_rx_ms = millis();
  g_link_seen = 1;
}

static void rx_byte(uint8_t byte) {
  switch (g_rx_state) {
    case WAIT_SYNC0:
      if (byte == SYNC0) g_rx_state = WAIT_SYNC1;
      break;
    case WAIT_SYNC1:
      g_rx_state = (byte == SYNC1) ? WAIT_TYPE : (byte == SYNC0 ? WAIT_SYNC1 : WAIT_SYNC0);
      break;
    case WAIT_TYPE:
      g_rx_type = byte;
      g_rx_crc = crc16_update(0xFFFF, byte);
      g_rx_state = WAIT_LEN;
      break;
    case WAIT_LEN:
      if (byte > MAX_PAYLOAD) {
        reject_frame();
        break;
      }
      g_rx_len = byte;
      g_rx_pos = 0;
      g_rx_crc = crc16_update(g_rx_crc, byte);
      g_rx_state = byte ? IN_PAYLOAD : WAIT_CRC_LO;
      break;
    case IN_PAYLOAD:
      g_rx_buf[g_rx_pos++] = byte;
      g_rx_crc = crc16_update(g_rx_crc, byte);
      if (g_rx_pos == g_rx_len) g_rx_state = WAIT_CRC_LO;
      break;
    case WAIT_CRC_LO:
      if (byte != (g_rx_crc & 0xFF)) {
        reject_frame();
        break;
      }
      g_rx_state = WAIT_CRC_HI;
      break;
    case WAIT_CRC_HI:
      g_rx_state = WAIT_SYNC0;
      if (byte != (g_rx_crc >> 8)) {
        reject_frame();
        break;
      }
      on_frame(g_rx_type, g_rx_buf, g_rx_len);
      break;
  }
}

// ----------------------------------------------------------------------------- telemetry
static uint16_t g_seq;

static void send_telemetry() {
  int32_t counts[2];
  uint32_t last_edge[2], interval[2];
  uint8_t seen[2];
  uint32_t now;
  noInterrupts();  // one consistent snapshot of the ISR's state
  now = micros();
  for (uint8_t w = 0; w < 2; w++) {
    counts[w] = g_counts[w];
    last_edge[w] = g_last_edge_us[w];
    interval[w] = g_interval_us[w];
    seen[w] = g_edges_seen[w];
  }
  interrupts();

  uint8_t p[TELEMETRY_LEN];
  uint8_t flags = g_flags;
#if FAULT_PIN >= 0
  if (digitalRead(FAULT_PIN) == LOW) flags |= FLAG_FAULT;
#endif
  put16(p + 0, g_seq++);
  p[2] = flags;
  put32(p + 3, now);
  put32(p + 7, (uint32_t)counts[0]);
  put32(p + 11, (uint32_t)counts[1]);
  for (uint8_t w = 0; w < 2; w++) {
    bool fresh = seen[w] >= 2 && (uint32_t)(now - last_edge[w]) <= EDGE_STALE_US;
    put32(p + 15 + 4 * w, fresh ? interval[w] : 0);
  }
  put16(p + 23, (uint16_t)g_duty[0]);
  put16(p + 25, (uint16_t)g_duty[1]);
  put16(p + 27, g_rx_errors);
  send_frame(MSG_TELEMETRY, p, TELEMETRY_LEN);
  g_flags &= ~FLAG_RX_ERROR;
}

// ----------------------------------------------------------------------------- main
static uint32_t g_next_tx_us;

void setup() {
  wdt_disable();
  for (uint8_t w = 0; w < 2; w++) {
    pinMode(IN1_PIN[w], OUTPUT);
    pinMode(IN2_PIN[w], OUTPUT);
    pinMode(PWM_PIN[w], OUTPUT);
    pinMode(ENC_A_BIT[w], INPUT_PULLUP);  // port D bit n is Arduino pin Dn
    if (QUADRATURE[w]) pinMode(ENC_B_BIT[w], INPUT_PULLUP);
  }
  stop_outputs();
#if FAULT_PIN >= 0
  pinMode(FAULT_PIN, INPUT_PULLUP);
#endif
  // Timer1 (D9, D10) to ~3.9 kHz phase-correct PWM (prescaler 8): quieter than the 490 Hz
  // default and within what an L298N switches cleanly.
  TCCR1B = (TCCR1B & 0xF8) | 0x02;

  uint8_t pins = PIND;
  for (uint8_t w = 0; w < 2; w++) {
    uint8_t a = (pins >> ENC_A_BIT[w]) & 1;
    uint8_t b = QUADRATURE[w] ? (pins >> ENC_B_BIT[w]) & 1 : 0;
    g_state[w] = (a << 1) | b;
  }
  uint8_t mask = 0;
  for (uint8_t w = 0; w < 2; w++) {
    mask |= 1 << ENC_A_BIT[w];
    if (QUADRATURE[w]) mask |= 1 << ENC_B_BIT[w];
  }
  PCMSK2 = mask;         // only the encoder pins of port D (never D0/D1, the UART)
  PCIFR = 1 << PCIF2;    // clear a pending flag from the set-up
  PCICR |= 1 << PCIE2;

  Serial.begin(BAUD);
  g_next_tx_us = micros();
  wdt_enable(WDTO_120MS);
}

void loop() {
  wdt_reset();
  while (Serial.available() > 0) rx_byte((uint8_t)Serial.read());

  bool silent = !g_link_seen || (uint32_t)(millis() - g_last_rx_ms) > LINK_TIMEOUT_MS;
  if (silent && (g_duty[0] != 0 || g_duty[1] != 0)) {
    stop_outputs();
    g_flags |= FLAG_LINK_WATCHDOG;
  }

  uint32_t now = micros();
  if ((int32_t)(now - g_next_tx_us) >= 0) {
    send_telemetry();
    g_next_tx_us += TELEMETRY_PERIOD_US;
    if ((int32_t)(now - g_next_tx_us) > (int32_t)TELEMETRY_PERIOD_US) g_next_tx_us = now;  // fell behind
  }
}

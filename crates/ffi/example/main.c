/* The smallest firmware that uses MiLSD from C: size the arena, detect segments in a
 * 256x256 test frame, print them over semihosting, exit 0 when some were found.
 * Built and run under QEMU (mps2-an500, Cortex-M7) by run.sh. */
#include <stddef.h>
#include <stdint.h>

#include "milsd.h"
#include "model.h" /* milsd export --c-header: milsd_model[], MILSD_MODEL_* sizes */

void semihost_print(const char *s);
void semihost_exit(int code);

static uint8_t arena[MILSD_MODEL_STREAMED_ARENA_BYTES] __attribute__((aligned(4)));
static uint8_t frame[256 * 256];
static MilsdSegment segments[300];

/* Decimal text of v (non-negative) into buf; returns the end. */
static char *put_uint(char *buf, uint32_t v) {
    char tmp[10];
    int n = 0;
    do {
        tmp[n++] = (char)('0' + v % 10);
        v /= 10;
    } while (v);
    while (n) *buf++ = tmp[--n];
    return buf;
}

/* "x.yy" with two decimals. */
static char *put_fixed(char *buf, float v) {
    uint32_t c = (uint32_t)(v * 100.0f + 0.5f);
    buf = put_uint(buf, c / 100);
    *buf++ = '.';
    *buf++ = (char)('0' + c / 10 % 10);
    *buf++ = (char)('0' + c % 10);
    return buf;
}

int main(void) {
    /* A synthetic room: a bright box, two diagonals and a gradient. */
    for (uint32_t y = 0; y < 256; y++)
        for (uint32_t x = 0; x < 256; x++) {
            uint32_t room = (x >= 40 && x < 200 && y >= 60 && y < 210) ? 80 : 20;
            uint32_t d1 = x > y ? x - y : y - x, s = x + y, d2 = s > 300 ? s - 300 : 300 - s;
            uint32_t edge = (d1 < 2 || d2 < 2) ? 120 : 0;
            frame[y * 256 + x] = (uint8_t)(room + edge + x / 8);
        }

    MilsdConfig config = milsd_default_config();
    size_t need = 0;
    MilsdStatus status = milsd_init(milsd_model, MILSD_MODEL_LEN, &config, &need);
    if (status != MILSD_STATUS_OK || need > sizeof arena) {
        semihost_print(milsd_status_message(status));
        semihost_print("\n");
        semihost_exit(1);
    }
    int32_t n = milsd_detect(milsd_model, MILSD_MODEL_LEN, &config, arena, sizeof arena, frame, sizeof frame,
                             segments, 300);
    if (n < 0) {
        semihost_print(milsd_status_message(n));
        semihost_print("\n");
        semihost_exit(1);
    }
    char line[96], *p = line;
    p = put_uint(p, (uint32_t)n);
    const char *tail = " segments, arena ";
    while (*tail) *p++ = *tail++;
    p = put_uint(p, (uint32_t)need);
    *p++ = '\n';
    *p = 0;
    semihost_print(line);
    for (int32_t i = 0; i < n && i < 5; i++) {
        MilsdSegment s = segments[i];
        p = line;
        *p++ = '(';
        p = put_fixed(p, s.x1);
        *p++ = ',';
        p = put_fixed(p, s.y1);
        *p++ = ')';
        *p++ = '-';
        *p++ = '(';
        p = put_fixed(p, s.x2);
        *p++ = ',';
        p = put_fixed(p, s.y2);
        *p++ = ')';
        *p++ = ' ';
        p = put_fixed(p, s.score);
        *p++ = '\n';
        *p = 0;
        semihost_print(line);
    }
    semihost_exit(n > 0 ? 0 : 1);
    return 0;
}

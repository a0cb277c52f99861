/* SHA-256 (FIPS 180-4) and HMAC-SHA256 (RFC 2104), portable C99, no allocation. */
#ifndef TH_SHA256_H
#define TH_SHA256_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

typedef struct {
    uint32_t h[8];
    uint64_t length; /* bytes hashed so far */
    uint8_t block[64];
    size_t fill;
} th_sha256_ctx;

void th_sha256_init(th_sha256_ctx *c);
void th_sha256_update(th_sha256_ctx *c, const uint8_t *data, size_t n);
void th_sha256_final(th_sha256_ctx *c, uint8_t out[32]);
void th_sha256(const uint8_t *data, size_t n, uint8_t out[32]);
void th_hmac_sha256(const uint8_t *key, size_t key_len, const uint8_t *msg, size_t n,
                    uint8_t out[32]);

#ifdef __cplusplus
}
#endif

#endif

/* Mono 8/16-bit images from PNG (libpng) or binary PGM (P5) files. */
#pragma once

#include <stddef.h>
#include <stdint.h>

typedef struct {
  uint32_t width, height;
  int bits;      /* 8 or 16 */
  uint8_t* data; /* width*height pixels, row-major; 16-bit pixels in host byte order */
} MockImage;

/* Loads a mono PNG or PGM; returns 0, or -1 with a one-line reason in `error`. */
int mock_image_load(const char* path, MockImage* image, char* error, size_t error_size);
void mock_image_free(MockImage* image);

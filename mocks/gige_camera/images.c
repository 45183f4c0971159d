#include "images.h"

#include <png.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static int fail(char* error, size_t n, const char* path, const char* what) {
  snprintf(error, n, "%s: %s", path, what);
  return -1;
}

static int load_png(const char* path, MockImage* im, char* error, size_t n) {
  FILE* f = fopen(path, "rb");
  if (!f) return fail(error, n, path, "cannot open");
  png_structp png = png_create_read_struct(PNG_LIBPNG_VER_STRING, NULL, NULL, NULL);
  png_infop info = png ? png_create_info_struct(png) : NULL;
  if (!info) {
    png_destroy_read_struct(&png, NULL, NULL);
    fclose(f);
    return fail(error, n, path, "out of memory");
  }
  if (setjmp(png_jmpbuf(png))) {
    png_destroy_read_struct(&png, &info, NULL);
    fclose(f);
    free(im->data);
    im->data = NULL;
    return fail(error, n, path, "cannot decode PNG");
  }
  png_init_io(png, f);
  /* Stored sample values exactly: no gamma; 1/2/4-bit gray expanded to 8; 16-bit to host order. */
  int transforms = PNG_TRANSFORM_EXPAND;
#if __BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__
  transforms |= PNG_TRANSFORM_SWAP_ENDIAN;
#endif
  png_read_png(png, info, transforms, NULL);
  if (png_get_color_type(png, info) != PNG_COLOR_TYPE_GRAY) {
    png_destroy_read_struct(&png, &info, NULL);
    fclose(f);
    return fail(error, n, path, "not a single-channel (gray) PNG");
  }
  im->width = png_get_image_width(png, info);
  im->height = png_get_image_height(png, info);
  im->bits = png_get_bit_depth(png, info) == 16 ? 16 : 8;
  size_t row = (size_t)im->width * (im->bits / 8);
  png_bytepp rows = png_get_rows(png, info);
  im->data = malloc(row * im->height);
  if (im->data)
    for (uint32_t y = 0; y < im->height; y++) memcpy(im->data + y * row, rows[y], row);
  png_destroy_read_struct(&png, &info, NULL);
  fclose(f);
  return im->data ? 0 : fail(error, n, path, "out of memory");
}

static int load_pgm(const char* path, MockImage* im, char* error, size_t n) {
  FILE* f = fopen(path, "rb");
  if (!f) return fail(error, n, path, "cannot open");
  unsigned w, h, maxval;
  if (fscanf(f, "P5 %u %u %u", &w, &h, &maxval) != 3 || fgetc(f) == EOF || w == 0 || h == 0 || maxval == 0 ||
      maxval > 65535) {
    fclose(f);
    return fail(error, n, path, "not a binary PGM (P5) file");
  }
  int bytes = maxval > 255 ? 2 : 1;
  size_t size = (size_t)w * h * bytes;
  im->width = w;
  im->height = h;
  im->bits = 8 * bytes;
  im->data = malloc(size);
  if (!im->data || fread(im->data, 1, size, f) != size) {
    fclose(f);
    free(im->data);
    im->data = NULL;
    return fail(error, n, path, "truncated PGM data");
  }
  fclose(f);
  if (bytes == 2) /* PGM stores 16-bit samples big-endian */
    for (size_t i = 0; i < size; i += 2) {
      uint8_t t = im->data[i];
      uint16_t v = (uint16_t)(t << 8 | im->data[i + 1]);
      memcpy(im->data + i, &v, 2);
    }
  return 0;
}

int mock_image_load(const char* path, MockImage* im, char* error, size_t n) {
  memset(im, 0, sizeof *im);
  FILE* f = fopen(path, "rb");
  if (!f) return fail(error, n, path, "cannot open");
  unsigned char magic[8] = {0};
  size_t got = fread(magic, 1, sizeof magic, f);
  fclose(f);
  if (got == 8 && png_sig_cmp(magic, 0, 8) == 0) return load_png(path, im, error, n);
  if (got >= 2 && magic[0] == 'P' && magic[1] == '5') return load_pgm(path, im, error, n);
  return fail(error, n, path, "neither PNG nor binary PGM");
}

void mock_image_free(MockImage* im) {
  free(im->data);
  im->data = NULL;
}

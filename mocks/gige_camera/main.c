/* photopose-mock-gige: a GigE Vision camera on a loopback address serving image files.
 *
 *   photopose-mock-gige [--address 127.0.0.1] [--serial PP0001] [--trigger-rate HZ]
 *                       [--lost-ratio R] [--mono12 yes|no] FILE...
 *
 * Built on Aravis's own fake GV camera (arv_gv_fake_camera_new_full), so clients talk real
 * GVCP/GVSP over UDP. Each frame sent (free run or per trigger) is the next file, in the
 * order given, cycling. The sensor is the files' size (all must match); a region of
 * interest crops it. Mono8, Mono12 (unpacked, 2 bytes a pixel) and Mono16 are served, each
 * with the file's top bits: an 8-bit file is shifted up (8 bits for Mono16, 4 for Mono12),
 * a 16-bit file shifted down (8 bits for Mono8, 4 for Mono12). The fake's own GenICam XML
 * offers no Mono12; unless --mono12 no, the camera serves that XML with a Mono12 entry
 * added to PixelFormat (see with_mono12), like a metrology camera. Exposure and
 * gain are accepted and read back but do not change the pixels, so tests can compare
 * frames with the files exactly. --lost-ratio drops that fraction of GVSP packets (a bad
 * cable), to test that incomplete frames are never delivered as good. Prints "ready ADDRESS WIDTHxHEIGHT" when listening and
 * exits cleanly on SIGINT/SIGTERM.
 */
#include <arv.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "images.h"

typedef struct {
  MockImage* images;
  int n_images;
  int next;
  ArvFakeCamera* camera;
} Served;

/* Called by the fake camera's thread for every frame, under its fill-pattern mutex. */
static void fill(ArvBuffer* buffer, void* data, guint32 exposure_time_us, guint32 gain, ArvPixelFormat pixel_format) {
  Served* served = data;
  const MockImage* im = &served->images[served->next];
  served->next = (served->next + 1) % served->n_images;

  guint32 width = arv_buffer_get_image_width(buffer), height = arv_buffer_get_image_height(buffer);
  guint32 x0 = arv_buffer_get_image_x(buffer), y0 = arv_buffer_get_image_y(buffer);
  /* Aravis's fake sizes the payload by the format's bits (16 for unpacked Mono12). */
  int out_bits = pixel_format == ARV_PIXEL_FORMAT_MONO_16 ? 16 : pixel_format == ARV_PIXEL_FORMAT_MONO_12 ? 12 : 8;
  int out_bytes = out_bits > 8 ? 2 : 1;
  /* The fake sends payload bytes from the buffer; never write past them. */
  size_t payload = arv_fake_camera_get_payload(served->camera);
  if ((size_t)width * height * out_bytes > payload || x0 + width > im->width || y0 + height > im->height) {
    fprintf(stderr, "photopose-mock-gige: frame %ux%u+%u+%u does not fit (payload %zu)\n", width, height, x0, y0, payload);
    return;
  }
  guint8* out = (guint8*)arv_buffer_get_data(buffer, NULL);
  if (im->bits == 8 && out_bytes == 1) { /* the common case, row by row */
    for (guint32 y = 0; y < height; y++) memcpy(out + (size_t)y * width, im->data + (size_t)(y0 + y) * im->width + x0, width);
    return;
  }
  for (guint32 y = 0; y < height; y++) {
    for (guint32 x = 0; x < width; x++) {
      size_t src = (size_t)(y0 + y) * im->width + x0 + x, dst = (size_t)y * width + x;
      guint16 v = im->bits == 16 ? ((const guint16*)im->data)[src] : (guint16)(im->data[src] << 8);
      v >>= 16 - out_bits;
      if (out_bytes == 2)
        memcpy(out + 2 * dst, &v, 2); /* GVSP Mono12/Mono16 are little-endian, as is this host */
      else
        out[dst] = (guint8)v;
    }
  }
}

/* Writes Aravis's fake-camera GenICam XML (arv-fake-camera.xml, from the installed Aravis,
 * LGPL-2.1-or-later like the library) with a Mono12 entry added to its PixelFormat
 * enumeration to a temporary file, for arv_gv_fake_camera_new_full. Patched at run time
 * rather than copied so the XML always matches the registers of the Aravis it runs on.
 * Returns the file's path (g_free it, unlink it) or NULL with a message in error. */
static char* with_mono12(char* error, size_t n) {
  ArvFakeCamera* stock = arv_fake_camera_new("stock");
  size_t size = 0;
  const char* xml = arv_fake_camera_get_genicam_xml(stock, &size);
  char* text = xml ? g_strndup(xml, size) : NULL;
  g_object_unref(stock);
  const char* enumeration = text ? strstr(text, "<Enumeration Name=\"PixelFormat\"") : NULL;
  const char* value = enumeration ? strstr(enumeration, "<pValue>") : NULL;
  if (!value) {
    snprintf(error, n, "Aravis's fake-camera XML has no PixelFormat enumeration to add Mono12 to");
    g_free(text);
    return NULL;
  }
  char* patched = g_strdup_printf("%.*s<EnumEntry Name=\"Mono12\" NameSpace=\"Standard\">\n"
                                  "\t\t\t<Value>%u</Value>\n\t\t</EnumEntry>\n\t\t%s",
                                  (int)(value - text), text, (unsigned)ARV_PIXEL_FORMAT_MONO_12, value);
  g_free(text);
  char* path = NULL;
  GError* gerror = NULL;
  int fd = g_file_open_tmp("photopose-mock-gige-XXXXXX.xml", &path, &gerror);
  if (fd >= 0) {
    close(fd);
    if (!g_file_set_contents(path, patched, -1, &gerror)) {
      unlink(path);
      g_clear_pointer(&path, g_free);
    }
  }
  if (!path) snprintf(error, n, "cannot write the GenICam XML: %s", gerror->message);
  g_clear_error(&gerror);
  g_free(patched);
  return path;
}

static volatile sig_atomic_t stop = 0;
static void on_signal(int sig) { stop = 1; }

static void usage(void) {
  fprintf(stderr, "usage: photopose-mock-gige [--address A] [--serial S] [--trigger-rate HZ] [--lost-ratio R] [--mono12 yes|no] FILE...\n");
  exit(2);
}

int main(int argc, char** argv) {
  const char* address = "127.0.0.1";
  const char* serial = "PP0001";
  double trigger_rate_hz = 500.0;
  double lost_ratio = 0.0;
  int mono12 = 1;
  int first = 1;
  for (; first < argc && strncmp(argv[first], "--", 2) == 0; first += 2) {
    if (first + 1 >= argc) usage();
    if (strcmp(argv[first], "--address") == 0)
      address = argv[first + 1];
    else if (strcmp(argv[first], "--serial") == 0)
      serial = argv[first + 1];
    else if (strcmp(argv[first], "--trigger-rate") == 0)
      trigger_rate_hz = atof(argv[first + 1]);
    else if (strcmp(argv[first], "--lost-ratio") == 0)
      lost_ratio = atof(argv[first + 1]);
    else if (strcmp(argv[first], "--mono12") == 0 && (strcmp(argv[first + 1], "yes") == 0 || strcmp(argv[first + 1], "no") == 0))
      mono12 = strcmp(argv[first + 1], "yes") == 0;
    else
      usage();
  }
  if (first >= argc || trigger_rate_hz <= 0 || lost_ratio < 0 || lost_ratio >= 1) usage();

  Served served = {.n_images = argc - first, .next = 0};
  served.images = calloc(served.n_images, sizeof(MockImage));
  for (int i = 0; i < served.n_images; i++) {
    char error[512];
    if (mock_image_load(argv[first + i], &served.images[i], error, sizeof error) != 0) {
      fprintf(stderr, "photopose-mock-gige: %s\n", error);
      return 2;
    }
    if (served.images[i].width != served.images[0].width || served.images[i].height != served.images[0].height ||
        served.images[i].bits != served.images[0].bits) {
      fprintf(stderr, "photopose-mock-gige: %s: size or depth differs from %s\n", argv[first + i], argv[first]);
      return 2;
    }
  }
  const MockImage* im0 = &served.images[0];

  char* genicam = NULL;
  if (mono12) {
    char error[512];
    if (!(genicam = with_mono12(error, sizeof error))) {
      fprintf(stderr, "photopose-mock-gige: %s\n", error);
      return 1;
    }
  }
  ArvGvFakeCamera* gv = arv_gv_fake_camera_new_full(address, serial, genicam);
  if (genicam) { /* read at creation */
    unlink(genicam);
    g_free(genicam);
  }
  if (!gv || !arv_gv_fake_camera_is_running(gv)) {
    fprintf(stderr, "photopose-mock-gige: cannot listen on %s (no interface with that address, or port 3956 busy)\n", address);
    return 1;
  }
  g_object_set(gv, "gvsp-lost-ratio", lost_ratio, NULL);
  ArvFakeCamera* camera = arv_gv_fake_camera_get_fake_camera(gv);
  served.camera = camera;
  arv_fake_camera_write_register(camera, ARV_FAKE_CAMERA_REGISTER_SENSOR_WIDTH, im0->width);
  arv_fake_camera_write_register(camera, ARV_FAKE_CAMERA_REGISTER_SENSOR_HEIGHT, im0->height);
  arv_fake_camera_write_register(camera, ARV_FAKE_CAMERA_REGISTER_WIDTH, im0->width);
  arv_fake_camera_write_register(camera, ARV_FAKE_CAMERA_REGISTER_HEIGHT, im0->height);
  arv_fake_camera_write_register(camera, ARV_FAKE_CAMERA_REGISTER_PIXEL_FORMAT,
                                 im0->bits == 16 ? ARV_PIXEL_FORMAT_MONO_16 : ARV_PIXEL_FORMAT_MONO_8);
  arv_fake_camera_set_trigger_frequency(camera, trigger_rate_hz);
  arv_fake_camera_set_fill_pattern(camera, fill, &served);

  struct sigaction sa;
  memset(&sa, 0, sizeof sa);
  sa.sa_handler = on_signal;
  sigaction(SIGINT, &sa, NULL);
  sigaction(SIGTERM, &sa, NULL);
  printf("ready %s %ux%u\n", address, im0->width, im0->height);
  fflush(stdout);
  while (!stop) usleep(20000);

  g_object_unref(gv); /* joins the camera's thread before the images go */
  for (int i = 0; i < served.n_images; i++) mock_image_free(&served.images[i]);
  free(served.images);
  return 0;
}

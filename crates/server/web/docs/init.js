// Starts Swagger UI on this server's OpenAPI document. Nothing is loaded from elsewhere:
// the validator badge (which would call an external service) is switched off.
(function () {
  'use strict';
  var failure = document.getElementById('failure');
  if (typeof window.SwaggerUIBundle !== 'function') {
    failure.hidden = false;
    failure.textContent = 'swagger-ui-bundle.js did not load, so the reference cannot be shown. The raw document is at ../openapi.json.';
    return;
  }
  var key = '';
  try {
    key = localStorage.getItem('motionglot.apiKey') || '';
  } catch (e) {
    key = '';
  }
  window.ui = window.SwaggerUIBundle({
    url: new URL('../openapi.json', window.location.href).pathname,
    dom_id: '#swagger-ui',
    deepLinking: true,
    validatorUrl: null,
    tryItOutEnabled: false,
    displayRequestDuration: true,
    defaultModelsExpandDepth: 0,
    docExpansion: 'list',
    // The playground's API key (if one is saved) is sent with "Try it out" requests too.
    requestInterceptor: function (request) {
      if (key && !request.headers.Authorization && !request.headers.authorization) {
        request.headers.Authorization = 'Bearer ' + key;
      }
      return request;
    },
    onComplete: function () {
      document.body.setAttribute('data-ready', 'true');
    },
  });
})();

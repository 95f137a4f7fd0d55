"""The language-model supervisor: configurations, provider adapters, the response cache, the tool loop."""
